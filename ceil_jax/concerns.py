"""The configuration's concerns (``config.CONCERNS``): the allowed values of every choice, the
frozen sub-configuration of each concern (protocol, acting, network, loss, replay, schedule,
evaluation, placement) with every field's meaning in its docstring, the settings of SPEC 7 and
the field checks ``config.Config`` validates with.  ``ceil_jax.config`` re-exports every name."""
from __future__ import annotations

import dataclasses
import math
import numbers


from . import tasks as T

LANE_MAPS = ("unroll", "vmap")
# What an update or an acting step does with a lane that has nothing due (its budget spent, or
# fewer updates due in a chunk than another lane): 'compute' computes it and keeps its old state
# (every run before session 37), 'skip' leaves its network's arithmetic out (lax.cond on its flag;
# unrolled lanes only).  The same parameters either way (tests/test_idle_lanes.py).
IDLE_LANES = ("compute", "skip")
# How the network's layers are computed (the same parameters and function either way, to float32
# rounding; network.py): 'fast' computes each convolution as one matrix product over its patches
# and LayerNorm with its gradient written out; 'flax' uses flax.linen.Conv and LayerNorm (XLA's
# convolution; the formulation before issue 21).  Measured on the 2-core machine (README
# "Performance"), the update ran ~1.3x faster with 'fast'.
KERNELS = ("fast", "flax")
# Kernel initialisers of the Q-network (the SPEC leaves initialisation open; flax's default first).
KERNEL_INITS = ("lecun_normal", "lecun_uniform", "he_normal", "he_uniform", "glorot_normal", "glorot_uniform")
TEACHERS = ("top_down", "language", "performance")
INTENTION_INPUTS = ("late", "early")  # SPEC 6b: after the encoder only (paper) / also as input planes
NORMS = ("none", "layer")  # SPEC 6b: LayerNorm before every ReLU
# The hidden layers' nonlinearity (issue 48): 'relu' (the paper's) or 'leaky_relu' (slope 0.01
# below 0, so a unit that is negative on every input of one intention still passes a gradient;
# measured on hil's failing seeds at 600K with (16, 32, 64, 64): the last convolution's channels
# alive under one intention only, 5 of 64 under get_wood for seed 0 and 0 of 64 under get_stone
# for seed 3, against 50-63 under the others, session 34).
ACTIVATIONS = ("relu", "leaky_relu")
LEAKY_SLOPE = 0.01
IMITATION_LOSSES = ("margin", "ce")  # SPEC 6b: the imitation loss of hil and fil
HAS_EXECUTIONS = ("ceil", "ahil")  # algorithms that write EXEC and OUTCOME records
UPDATE_UNITS = ("micro_step", "request")  # what replay_ratio counts gradient samples per
SUCCESS_HEADS = ("shared", "detached")  # whether the success loss's gradient reaches the shared layers
MARGIN_OVER = ("all", "wrong")  # the imitation term's competitors: every other legal decision, or the wrong ones
RHO_RULES = ("executions", "pops")  # SPEC 7b: rho from the learner's executions / from every popped instance (SPEC 5)
LEVEL_RULES = ("tree", "depth")  # SPEC 7b: an utterance's level by tree distance / by the stack depth it lands on
# Self-imitation of an execution's primitives that change nothing (a move into block or water; an
# interaction that does nothing there: nothing to pick up, no such recipe, or needs unmet):
# 'imitate' (SPEC 6: every decision inside an execution, at its execution's score) or 'drop'
# (weight 0).  Not in the SPEC or the paper: the option tests the
# loop explanation of docs/results.md (session 22); ceil and ahil only.
EXEC_NOOPS = ("imitate", "drop")
# How [do] is decided (SPEC 7c): 'argmax' (ceil: [do] joins the argmax of Q where the execution
# classifier's mask is open), 'gate' (SPEC 6, ahil: the classifier takes [do] where it opens),
# 'none' (hil, fil, frl: no [do]).  None takes the algorithm's: ceil argmax, ahil gate, else none.
DO_RULES = ("argmax", "gate", "none")
ALGO_DO_RULE = {"ceil": "argmax", "ahil": "gate", "hil": "none", "fil": "none", "frl": "none"}
# What an exploratory [do] (probability eps_do) does under do_rule 'argmax': 'take' executes there,
# 'open' only lets [do] into that decision's argmax.
DO_EXPLORES = ("take", "open")
# The execution classifier's labels (SPEC 7c): 'hindsight' (every instance of an intention the
# learner held, labelled when it is popped, at the state where it was pushed, plus the outcomes of
# [do]) or 'outcomes' (SPEC 6: the outcomes of [do] only).
SUCCESS_LABELS = ("hindsight", "outcomes")
# What a greedy talking decision must be, in a hindsight label, not to count as a mistake:
# 'teacher' (SPEC 7c as written: one the teacher accepts, a* alone among the primitives) or
# 'shortest' (also any other move on a shortest path to a*'s target: a tie the expert breaks by
# UP, DOWN, LEFT, RIGHT does not stop the learner's own policy from completing the intention), or
# 'outcome' (a greedy decision applied as the learner took it is judged by what followed: the
# instance's completion; one that was not applied, explored past or replaced by the teacher's
# answer, as 'shortest' judges it).  Under beta 1 every rejected decision is replaced, so
# 'outcome' labels as 'shortest' does; at beta 0 a talked instance is the learner's own policy
# but for exploration, and 'outcome' labels whether that policy completes it.
HINDSIGHT_JUDGES = ("teacher", "shortest", "outcome")
# What the learner does in its own episodes (own_episodes): 'talk' (every talking decision its
# greedy one, applied as taken at beta 0, each still a request) or 'execute' (its first decision
# is [do] of the main task, executed greedily: the episode is a test episode, one evaluative
# request, and its instances' labels are what the test measures).
OWN_MODES = ("talk", "execute")
# Where the communication objective's values live (SPEC 7c's known risk, measured on the get_coal
# proxy: the margin lifts the talking decisions' Q-values and TD's bootstrap carries the lift up
# the tree, 1.3 above Q([do]) at the start states where J_com's values differ by ~0.1):
# 'shared' (SPEC 6: one Q trained by TD and the margin, [do] in its argmax) or 'head' (a second
# head Q_com over the decisions trained by TD alone; Q, trained by the margin and self-imitation,
# picks the talking decision, and [do] is taken where the mask is open and Q_com([do]) is above
# Q_com of that decision: the argmax of J_com's values over [do] and what the learner would say).
JCOMS = ("shared", "head")
# Q_com's TD bootstrap (jcom 'head'): 'none' (r + gamma V(s') as is) or 'zero' (V(s') at most
# 0: every reward of the communication objective is a cost, so no true value is above 0; on the
# get_coal proxy one seed's Q_com rated talking +0.32 at the start states, session 33).
JCOM_BOUNDS = ("none", "zero")
# Q_com's target (jcom 'head'): 'td' (r + gamma V(s'), bootstrapped, as jcom_bound says) or 'mc'
# (the discounted return its episode actually paid from the decision on, replay.returns: no
# bootstrap, so no overrating compounds through it; on the proxy Q_com rated talking the root
# through at -0.09 to +0.32 where it cost ~0.4, session 33).
JCOM_TARGETS = ("td", "mc")
# What the margin (and self-imitation) terms move (SPEC 7c's known risk): 'both' (SPEC 6: the
# label's Q-value up and the best competitor's down) or 'down' (only the competitor down, the
# label's value held, so that TD alone sets the values [do] is compared with; algorithms with TD
# only: without it nothing would set the labels' values).
MARGIN_PUSHES = ("both", "down")

# Learn-from-scratch starts with the bake_pork tree plus get_iron, a plausible wrong utterance.
DEFAULT_KNOWN = tuple(T.NAMES[t] for t in T.subtree("bake_pork")) + ("get_iron",)


def _choice(label, value, allowed):
    if value not in allowed:
        raise ValueError(f"unknown {label} {value!r}; allowed: {', '.join(allowed)}")


def _fractions(label, value, prefix=""):
    """A triple of non-negative finite numbers summing to 1 (as floats), else ValueError."""
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 3 or not all(math.isfinite(x) and x >= 0 for x in out) or abs(sum(out) - 1.0) > 1e-6:
        raise ValueError(f"{label} must be {prefix}three fractions (transition, exec, outcome) >= 0 summing "
                         f"to 1, got {value!r}")
    return out


def _number(label, value):
    """A real number (not a bool), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{label} must be a number, got {value!r}")
    return value


MAX_CHANNELS = 1024


def _encoder(value) -> tuple[int, ...]:
    """The encoder's conv channels as a tuple of >= 3 integers in [1, MAX_CHANNELS], else ValueError."""
    shape = "a sequence of at least 3 conv channel counts (1x1, stride-2 3x3, any 3x3 ..., 1x1)"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"encoder must be {shape}, e.g. (16, 32, 64, 96, 64); got {value!r}")
    out = tuple(value)
    if len(out) < 3 or not all(isinstance(c, numbers.Integral) and not isinstance(c, bool) and 1 <= c <= MAX_CHANNELS
                               for c in out):
        raise ValueError(f"encoder must be {shape}, each an integer in [1, {MAX_CHANNELS}], e.g. "
                         f"(16, 32, 64, 96, 64); got {value!r}")
    return tuple(int(c) for c in out)


MAX_LANES = 1024  # seeds (x swept values) of one run: lanes of one compiled program

# The settings of SPEC 7 (learn from scratch; adapt a policy to shifted layouts, or to a new main
# task) and what a run of each takes where it differs from Config's defaults: the paper's teacher
# (top-down from scratch, performance when adapting), the layouts, and the adaptations' schedule
# (10K requests of adaptation are ~625 updates of ceil's default recipe: a target copy every
# 1,000 would never happen, so adaptation copies every 50).  ``setting_config`` applies them.
SETTINGS = ("scratch", "env_adapt", "task_adapt")
_ADAPT = dict(teacher="performance", budget=10_000, eval_every=1_000, target_every=50)
SETTING_DEFAULTS = {"scratch": dict(teacher="top_down", layout="train"),
                    "env_adapt": _ADAPT | dict(layout="shifted"),
                    "task_adapt": _ADAPT | dict(layout="train")}



def _positive_int(label, value, allow_none=False):
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{label} must be a positive integer{' or None' if allow_none else ''}, got {value!r}")


# --- the concerns --------------------------------------------------------------------------------
# Fields left None take the preset's value (PRESET_TABLE); every field lives in exactly one concern.


@dataclasses.dataclass(frozen=True)
class ProtocolConfig:
    """What one conversation is (SPEC 4-5, 7b).

    algo, teacher: ALGOS, TEACHERS.  task: the main task (it must have a subtask tree); layout:
    'train' or 'shifted', the distribution of training episodes (evaluation draws from the same one
    with the 'eval' key stream).
    episode_cap / decision_cap / exec_cap: primitive steps per episode (None: 4x the expert's mean
    for the main task), decisions per episode (None: 2x the primitive cap), primitive steps per
    execution (None: what is left of the episode's).
    exec_cap_scale: None (SPEC 4: an execution may use what is left of the episode's primitive
    steps, so a failed one ends its episode), or k > 0: an execution of a subtask i also ends after
    round(k * T*(i)) primitive steps (T*: the expert's mean steps for i on the training layouts; at
    least 1), so a failed execution hands the conversation back to the teacher.  The main task's
    execution keeps the SPEC's cap, so test-time evaluation is unchanged.
    known: task names the learner knows at the start (None: the bake_pork tree + get_iron).
    rho_rate: the performance teacher's moving-average rate; rho_floor: added to rho when sampling.
    rho_rule: RHO_RULES (SPEC 7b).  'executions': rho_u moves when an execution of u ends, toward
    its score (a cap that cuts it counts as a failure); talking pops do not count, so a learner that
    never executes keeps rho = 0.  'pops' (SPEC 5 before 7b): every popped instance of u, talking or
    executing, counts whether it was satisfied.
    level_rule: LEVEL_RULES (SPEC 7b), how the utterance-level histogram counts a talking decision.
    'tree': by the uttered task's distance to the root of the main task's tree (0 IV, 1 III, 2 II;
    3 or more, tasks outside the tree and primitives I); a push counts the pushed task, [do] the task
    it executes, [done] is not an utterance.  'depth' (before 7b): a push by the stack index it
    lands on, [do] by its intention's index.
    hindsight_judge: HINDSIGHT_JUDGES (SPEC 7c), which greedy talking decisions the hindsight
    labels the conversations emit count as no mistake: the teacher's accepted set ('teacher'),
    also every move on a shortest path ('shortest'), or every greedy decision applied as taken,
    the instance's completion judging it ('outcome'; the same as 'shortest' where beta is 1).
    own_episodes: the fraction of training episodes that are the learner's own: beta is 0 in them
    (every decision applied as the learner took it; the teacher still answers each talking one),
    whatever the schedule says elsewhere, and the learner takes its greedy decisions there (no
    exploration: an explored [done] or push, applied, would end instances the greedy policy
    completes).  Which episodes are chosen by a hash of the start layout
    (``protocol.own_episode``: no state, the layouts are drawn afresh each episode).  With
    hindsight_judge 'outcome' and own_episodes > 0 only their instances give hindsight labels: the
    learner's own policy completed each or did not, so the labels measure what the test measures
    (elsewhere a corrected decision counts as a mistake, which under-rates the learner).
    own_mode: OWN_MODES, what the learner does in its own episodes: 'talk' as above, or
    'execute' (ceil and ahil): its first decision there is [do] of the main task, executed with
    its greedy decisions (the mask opened for it), so an own episode costs one evaluative
    request and is a test episode from a training layout."""

    algo: str = "ceil"
    teacher: str = "top_down"
    task: str = "bake_pork"
    layout: str = "train"
    episode_cap: int | None = None
    decision_cap: int | None = None
    exec_cap: int | None = None
    exec_cap_scale: float | None = None
    known: tuple[str, ...] | None = None
    rho_rate: float = 0.01
    rho_floor: float = 0.01
    rho_rule: str = "executions"
    level_rule: str = "tree"
    hindsight_judge: str | None = None
    own_episodes: float | None = None
    own_mode: str | None = None


@dataclasses.dataclass(frozen=True)
class ActingConfig:
    """How many conversations a learner holds, how they are stepped (SPEC 8) and how its
    decisions are taken (SPEC 7c).

    n_worlds: conversations per learner advancing in lock step; bank_size: fresh layouts held for
    auto-reset, regenerated between chunks (None: 4 * n_worlds); chunk: micro-steps per jitted
    acting chunk.  do_rule: DO_RULES, how [do] is decided (None: the algorithm's, ALGO_DO_RULE;
    ceil may take 'gate', SPEC 6's rule, to compare; ahil keeps 'gate'); do_explore: DO_EXPLORES,
    what an exploratory [do] does under 'argmax'."""

    n_worlds: int = 32
    bank_size: int | None = None
    chunk: int = 32
    do_rule: str | None = None
    do_explore: str = "take"


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """The Q-network (SPEC 6, 6b).

    intention_input: INTENTION_INPUTS (after the encoder only, the paper, or also as input planes);
    norm: NORMS (LayerNorm before every ReLU); success_head: SUCCESS_HEADS, 'shared' (SPEC 6: the
    success head's cross-entropy trains the layers it shares with the Q head) or 'detached' (it
    trains the head alone, on the same features); kernel_init: KERNEL_INITS (the success head's bias
    starts at -3 whatever it is); kernels: KERNELS, how the layers are computed (it changes how,
    never what, the network computes; docs/performance.md); encoder: the channels of every
    convolution in order (a 1x1, the stride-2 3x3, any number of 3x3 layers on the 4x4 map, a last
    1x1; at least 3 entries; the paper's is network.PAPER_ENCODER, (16, 32, 64, 96, 128, 64));
    jcom: JCOMS, whether J_com's values are Q's own ('shared') or a separate head ('head': ceil
    with do_rule 'argmax' only); jcom_bound: JCOM_BOUNDS, whether the head's TD bootstrap is
    bounded by 0 ('zero'; jcom 'head' only); jcom_target: JCOM_TARGETS, the head's target, TD
    ('td') or its episode's return from the decision on ('mc'; jcom 'head' only; left None under
    jcom 'shared' it is 'td'); activation:
    ACTIVATIONS, the hidden layers' nonlinearity ('leaky_relu': slope LEAKY_SLOPE below 0)."""

    intention_input: str | None = None
    norm: str | None = None
    success_head: str | None = None
    encoder: tuple[int, ...] | None = None
    jcom: str | None = None
    jcom_bound: str = "none"
    jcom_target: str | None = None
    activation: str | None = None
    kernel_init: str = "lecun_normal"
    kernels: str = "fast"


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """The fused loss and its optimizer (SPEC 6, 6b).

    imitation_loss: IMITATION_LOSSES (hil and fil only may use 'ce'; ceil and ahil keep the
    margin); td_corrected: whether a corrected decision's transition (the learner's u paired with
    the state the teacher's answer produced) enters TD (its margin label is kept either way);
    margin_over: MARGIN_OVER, the competitors of an instructive label in the imitation term: 'all'
    (SPEC 6: every other legal decision but [do]) or 'wrong' (only the decisions the teacher would
    reject, so that two correct decisions of one state, e.g. a push of chain[0] and a*, never demand
    opposite orders and TD on costs is left to rank them; self-imitation keeps 'all'); grad_clip:
    global gradient-norm clipping per learner (0: none); exec_noops: EXEC_NOOPS, whether
    self-imitation copies an execution's primitives that change nothing ('imitate', SPEC 6) or gives
    them weight 0 ('drop'; ceil and ahil only); success_labels: SUCCESS_LABELS, what the execution
    classifier learns from (SPEC 7c hindsight labels, or SPEC 6's [do] outcomes only);
    margin_push: MARGIN_PUSHES, what the margin and self-imitation terms move ('down': only the
    competitors, the labels' values left to TD; ceil only)."""

    imitation_loss: str | None = None
    td_corrected: bool | None = None
    margin_over: str | None = None
    grad_clip: float | None = None
    exec_noops: str = "imitate"
    success_labels: str = "hindsight"
    margin_push: str = "both"


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """The replay and how batches are drawn from it (SPEC 6).

    replay_capacity: records per learner; replay_split: fractions of it held for each record kind
    (transition, exec, outcome; None: all to transitions for algorithms without executions, else
    0.5/0.4/0.1); batch_size: records per update; batch_shares: 'uniform' (records drawn uniformly
    from the whole replay) or fractions (transition, exec, outcome) of each batch drawn from each
    kind."""

    replay_capacity: int = 1_000_000
    replay_split: tuple[float, float, float] | None = None
    batch_size: int | None = None
    batch_shares: tuple[float, float, float] | str | None = None


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """When things happen: what the Python driver steers between compiled calls (none of it
    changes a compiled program).

    budget: feedback requests per learner; seeds: independent learners in one program;
    replay_ratio: gradient samples per update_unit (UPDATE_UNITS: per micro-step, every decision
    including the silent ones inside executions, or per feedback request, so that the updates a
    budget buys do not depend on how much the learner executes); learning_starts: records in the
    replay before the first update; target_every: updates between hard target-network copies;
    eval_every: requests between evaluations.
    beta, beta_end, beta_decay (SPEC 6b, DAgger's mixture): a wrong talking decision is replaced by
    the teacher's answer before it is applied with probability beta, which goes linearly from
    ``beta`` to ``beta_end`` over the first ``beta_decay`` fraction of the budget (beta 0 is
    Algorithm 1 as written, "follow the learner"; 1 "follow the teacher").  Executions are never
    corrected.
    frl_eps_*: frl's epsilon decays from start to end over the first fraction of the budget.
    redo_every, redo_threshold (issue 48; ReDo, Sokar et al. 2023): every ``redo_every`` updates
    (0: never) the units of every hidden layer whose mean activation on a replay batch is at most
    ``redo_threshold`` times their layer's mean are recycled: their incoming weights drawn afresh,
    their outgoing weights zeroed (the network's output on that batch is unchanged), and their
    optimizer moments reset (``recycle``)."""

    budget: int = 300_000
    seeds: int = 1
    replay_ratio: float | None = None
    update_unit: str | None = None
    learning_starts: int = 1_000
    target_every: int = 1_000
    eval_every: int = 15_000
    beta: float | None = None
    beta_end: float | None = None
    beta_decay: float | None = None
    frl_eps_start: float = 1.0
    frl_eps_end: float = 0.05
    frl_eps_fraction: float = 0.1
    redo_every: int = 0
    redo_threshold: float = 0.1


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """What a learner is measured on: eval_layouts unseen layouts drawn with eval_seed (fixed for a
    run), and heldout_states expert-labelled states whose greedy accuracy is reported."""

    eval_layouts: int = 100
    eval_seed: int = 0
    heldout_states: int = 1024


@dataclasses.dataclass(frozen=True)
class PlacementConfig:
    """Where the lanes (seeds x swept values) run; neither changes what a lane computes.

    lane_map: LANE_MAPS, 'unroll' (one convolution per learner inside the compiled program) or
    'vmap' (batched weights; measured 2-3x slower on XLA:CPU, docs/performance.md); devices: how
    many of the local devices the lanes spread over (None: all of them; on CPU the host device
    count is set before JAX starts, see ``ceil_jax.devices``).  Lanes are split over a (lane, batch)
    device mesh: gcd(lanes, devices) groups of lanes, and the rest of the devices split each
    update's batch, their gradients summed.  Over several processes (``jax.distributed``, started
    by ``ceil_jax.devices``) the mesh spans every process's devices and devices must be None.
    idle_lanes: IDLE_LANES, whether a lane with nothing due (budget spent, or fewer updates due in
    a chunk than another lane) is computed and its result dropped ('compute') or left out
    ('skip'; with lane_map 'unroll', else computed)."""

    lane_map: str = "unroll"
    devices: int | None = None
    idle_lanes: str = "skip"


CONCERNS = {"protocol": ProtocolConfig, "acting": ActingConfig, "network": NetworkConfig, "loss": LossConfig,
            "replay": ReplayConfig, "schedule": ScheduleConfig, "evaluation": EvaluationConfig,
            "placement": PlacementConfig}
# flat field name -> its concern; every name in exactly one concern (checked here, at import)
FIELD_CONCERN = {f.name: concern for concern, cls in CONCERNS.items() for f in dataclasses.fields(cls)}
assert len(FIELD_CONCERN) == sum(len(dataclasses.fields(c)) for c in CONCERNS.values()), "a field in two concerns"
assert not set(FIELD_CONCERN) & (set(CONCERNS) | {"preset"})
FIELDS = ("preset",) + tuple(FIELD_CONCERN)  # every flat field name, in order
DEFAULTS = {"preset": "default"} | {f.name: f.default for cls in CONCERNS.values() for f in dataclasses.fields(cls)}
