"""Configuration: ``Config`` (static, hashable) and ``Values`` (a pytree of sweepable numbers).

``Config`` composes one frozen sub-configuration per concern (``CONCERNS``): protocol, acting,
network, loss, replay, schedule, evaluation, placement.  It is built from flat field names
(``Config(algo="hil", n_worlds=8)``, as the CLI, ``--set`` and a run's config.json spell them) or
from sub-configurations, and reads flat (``config.n_worlds`` is ``config.acting.n_worlds``).  The
caches of compiled programs, evaluators and held-out sets are keyed on the sub-configurations that
shape them (``training.program_key``, ``training.evaluation_config``, ``heldout.expert_states``),
so a field added to a concern keys every cache that concern keys.  Everything is validated at
construction time, before any jit.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import jax.numpy as jnp
import numpy as np
from flax import struct

from . import tasks as T
from . import world as W
from .presets import ALGOS, PAPER_LR, PRESET_TABLE, PRESETS, SPEC_VALUES, preset_fields, preset_values  # noqa: F401

LANE_MAPS = ("unroll", "vmap")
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
# Where the communication objective's values live (SPEC 7c's known risk, measured on the get_coal
# proxy: the margin lifts the talking decisions' Q-values and TD's bootstrap carries the lift up
# the tree, 1.3 above Q([do]) at the start states where J_com's values differ by ~0.1):
# 'shared' (SPEC 6: one Q trained by TD and the margin, [do] in its argmax) or 'head' (a second
# head Q_com over the decisions trained by TD alone; Q, trained by the margin and self-imitation,
# picks the talking decision, and [do] is taken where the mask is open and Q_com([do]) is above
# Q_com of that decision: the argmax of J_com's values over [do] and what the learner would say).
JCOMS = ("shared", "head")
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
    the instance's completion judging it ('outcome'; the same as 'shortest' where beta is 1)."""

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
    hindsight_judge: str = "teacher"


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
    with do_rule 'argmax' only)."""

    intention_input: str | None = None
    norm: str | None = None
    success_head: str | None = None
    encoder: tuple[int, ...] | None = None
    jcom: str = "shared"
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
    frl_eps_*: frl's epsilon decays from start to end over the first fraction of the budget."""

    budget: int = 150_000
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
    by ``ceil_jax.devices``) the mesh spans every process's devices and devices must be None."""

    lane_map: str = "unroll"
    devices: int | None = None


CONCERNS = {"protocol": ProtocolConfig, "acting": ActingConfig, "network": NetworkConfig, "loss": LossConfig,
            "replay": ReplayConfig, "schedule": ScheduleConfig, "evaluation": EvaluationConfig,
            "placement": PlacementConfig}
# flat field name -> its concern; every name in exactly one concern (checked here, at import)
FIELD_CONCERN = {f.name: concern for concern, cls in CONCERNS.items() for f in dataclasses.fields(cls)}
assert len(FIELD_CONCERN) == sum(len(dataclasses.fields(c)) for c in CONCERNS.values()), "a field in two concerns"
assert not set(FIELD_CONCERN) & (set(CONCERNS) | {"preset"})
FIELDS = ("preset",) + tuple(FIELD_CONCERN)  # every flat field name, in order
DEFAULTS = {"preset": "default"} | {f.name: f.default for cls in CONCERNS.values() for f in dataclasses.fields(cls)}


@dataclasses.dataclass(frozen=True, init=False)
class Config:
    """Static configuration of a learner-teacher system (hashable; changes recompile): a preset
    and one sub-configuration per concern (``CONCERNS``; their docstrings describe every field).

    ``Config(**flat_fields)`` or ``Config(protocol=ProtocolConfig(...), ..., **flat_fields)`` (flat
    fields apply on top of the given sub-configurations); ``config.n_worlds`` reads a field from
    its concern.  Fields left None take the preset's value (``preset_fields``: intention_input,
    norm, imitation_loss, beta, beta_end, beta_decay, td_corrected, grad_clip, batch_shares,
    replay_ratio, update_unit, margin_over, batch_size, success_head, encoder), and ``values()`` gives the
    preset's learning rate and other Values (``preset_values``)."""

    preset: str
    protocol: ProtocolConfig
    acting: ActingConfig
    network: NetworkConfig
    loss: LossConfig
    replay: ReplayConfig
    schedule: ScheduleConfig
    evaluation: EvaluationConfig
    placement: PlacementConfig

    def __init__(self, preset: str = "default", **kw):
        parts = {}
        for concern, cls in CONCERNS.items():
            part = kw.pop(concern, None)
            if part is None:
                part = cls()
            elif not isinstance(part, cls):
                raise ValueError(f"{concern} must be a {cls.__name__}, got {type(part).__name__}")
            parts[concern] = part
        unknown = sorted(set(kw) - set(FIELD_CONCERN))
        if unknown:
            raise TypeError(f"Config got unknown field(s) {', '.join(unknown)}; allowed: {', '.join(FIELDS)}")
        for concern in parts:
            own = {k: v for k, v in kw.items() if FIELD_CONCERN[k] == concern}
            if own:
                parts[concern] = dataclasses.replace(parts[concern], **own)
        object.__setattr__(self, "preset", preset)
        for concern, part in parts.items():
            object.__setattr__(self, concern, part)
        self._validate()

    def __getattr__(self, name):
        """A flat field, read from its concern (only called when ordinary lookup fails)."""
        concern = FIELD_CONCERN.get(name)
        if concern is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return getattr(object.__getattribute__(self, concern), name)

    def _put(self, name, value):
        """Set a flat field during construction (its concern replaced by a copy)."""
        concern = FIELD_CONCERN[name]
        object.__setattr__(self, concern, dataclasses.replace(getattr(self, concern), **{name: value}))

    def _validate(self):
        _choice("algorithm", self.algo, ALGOS)
        _choice("teacher", self.teacher, TEACHERS)
        _choice("preset", self.preset, PRESETS)
        for name, value in preset_fields(self.preset, self.algo).items():
            if getattr(self, name) is None:
                self._put(name, value)
        self._check_6b()
        t = T.index(self.task)
        if T.CHILDREN[t, 0] < 0:
            with_tree = [n for i, n in enumerate(T.NAMES) if T.CHILDREN[i, 0] >= 0]
            raise ValueError(f"main task {self.task!r} has no subtask tree; allowed: {', '.join(with_tree)}")
        _choice("layout distribution", self.layout, ("train", "shifted"))
        _positive_int("n_worlds", self.n_worlds)
        for name in ("episode_cap", "decision_cap", "exec_cap", "bank_size"):
            _positive_int(name, getattr(self, name), allow_none=True)
        if self.exec_cap_scale is not None:
            k = _number("exec_cap_scale", self.exec_cap_scale)
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"exec_cap_scale must be None or a finite number > 0, got {k!r}")
        if isinstance(self.known, str):
            raise ValueError(f"known must be a sequence of task names, not the string {self.known!r}")
        if self.known is not None:
            try:
                self._put("known", tuple(self.known))
            except TypeError:
                raise ValueError(f"known must be a sequence of task names, got {self.known!r}") from None
            for k in self.known:
                T.index(k)
        for name in ("rho_rate", "rho_floor", "replay_ratio", "frl_eps_start", "frl_eps_end", "frl_eps_fraction"):
            _number(name, getattr(self, name))
        if not (0.0 < self.rho_rate <= 1.0):
            raise ValueError(f"rho_rate must lie in (0, 1], got {self.rho_rate}")
        if not (self.rho_floor > 0.0 and math.isfinite(self.rho_floor)):
            raise ValueError(f"rho_floor must be a positive finite number, got {self.rho_floor}")
        for name in ("budget", "seeds", "batch_size", "replay_capacity", "chunk", "target_every",
                     "eval_every", "eval_layouts", "heldout_states"):
            _positive_int(name, getattr(self, name))
        if self.seeds > MAX_LANES:
            raise ValueError(f"seeds must be at most {MAX_LANES:,} (the lanes of one program, each with its own "
                             f"network, optimizer and replay), got {self.seeds:,}")
        if self.budget > 2 ** 31 - 1:
            raise ValueError(f"budget must be at most 2**31 - 1 requests (counted in int32), got {self.budget}")
        ls = self.learning_starts
        if isinstance(ls, bool) or not isinstance(ls, numbers.Integral) or ls < 0:
            raise ValueError(f"learning_starts must be an integer >= 0, got {ls!r}")
        es = self.eval_seed
        if isinstance(es, bool) or not isinstance(es, numbers.Integral) or not -2 ** 63 <= es < 2 ** 63:
            raise ValueError(f"eval_seed must be a 64-bit integer, got {es!r}")
        if self.batch_size > self.replay_capacity:
            raise ValueError(f"batch_size {self.batch_size} is larger than the replay ({self.replay_capacity} records)")
        if not (self.replay_ratio > 0 and math.isfinite(self.replay_ratio)):
            raise ValueError(f"replay_ratio must be a positive finite number, got {self.replay_ratio}")
        _choice("rho_rule", self.rho_rule, RHO_RULES)
        _choice("level_rule", self.level_rule, LEVEL_RULES)
        _choice("lane_map", self.lane_map, LANE_MAPS)
        _choice("kernel_init", self.kernel_init, KERNEL_INITS)
        _choice("kernels", self.kernels, KERNELS)
        _positive_int("devices", self.devices, allow_none=True)
        if not (0 <= self.frl_eps_end <= self.frl_eps_start <= 1 and 0 < self.frl_eps_fraction <= 1):
            raise ValueError("frl epsilon schedule needs 0 <= end <= start <= 1 and 0 < fraction <= 1")

    def _check_6b(self):
        _choice("intention_input", self.intention_input, INTENTION_INPUTS)
        _choice("update_unit", self.update_unit, UPDATE_UNITS)
        _choice("margin_over", self.margin_over, MARGIN_OVER)
        _choice("success_head", self.success_head, SUCCESS_HEADS)
        _choice("norm", self.norm, NORMS)
        _choice("imitation_loss", self.imitation_loss, IMITATION_LOSSES)
        self._put("encoder", _encoder(self.encoder))
        if self.imitation_loss == "ce" and self.algo not in ("hil", "fil"):
            raise ValueError(f"imitation_loss 'ce' is only for hil and fil (SPEC 6b); {self.algo} keeps 'margin'")
        for name in ("beta", "beta_end"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a number in [0, 1], got {v!r}")
        if isinstance(self.beta_decay, bool) or not isinstance(self.beta_decay, (int, float)) \
                or not 0.0 < self.beta_decay <= 1.0:
            raise ValueError(f"beta_decay must be a fraction of the budget in (0, 1], got {self.beta_decay!r}")
        if not isinstance(self.td_corrected, bool):
            raise ValueError(f"td_corrected must be True or False, got {self.td_corrected!r}")
        _choice("exec_noops", self.exec_noops, EXEC_NOOPS)
        _choice("success_labels", self.success_labels, SUCCESS_LABELS)
        _choice("margin_push", self.margin_push, MARGIN_PUSHES)
        _choice("hindsight_judge", self.hindsight_judge, HINDSIGHT_JUDGES)
        if self.margin_push != "both" and self.algo != "ceil":
            raise ValueError(f"margin_push {self.margin_push!r} is only for ceil: {self.algo} has no TD term to set "
                             "the labels' values (its value must stay 'both')")
        _choice("do_explore", self.do_explore, DO_EXPLORES)
        own_rule = ALGO_DO_RULE[self.algo]
        if self.do_rule is None:
            self._put("do_rule", own_rule)
        _choice("do_rule", self.do_rule, DO_RULES)
        allowed_rules = {"ceil": ("argmax", "gate"), "ahil": ("gate",)}.get(self.algo, ("none",))
        if self.do_rule not in allowed_rules:
            raise ValueError(f"do_rule {self.do_rule!r} is not for {self.algo}; allowed: {', '.join(allowed_rules)} "
                             "(ceil: 'argmax', SPEC 7c, or 'gate', SPEC 6's rule; ahil, the ablation, keeps 'gate'; "
                             "hil, fil and frl have no [do])")
        _choice("jcom", self.jcom, JCOMS)
        if self.jcom == "head" and (self.algo, self.do_rule) != ("ceil", "argmax"):
            raise ValueError(f"jcom 'head' is only for ceil with do_rule 'argmax' (its Q_com decides [do]); "
                             f"this is {self.algo} with do_rule {self.do_rule!r}")
        if self.exec_noops != "imitate" and self.algo not in HAS_EXECUTIONS:
            raise ValueError(f"exec_noops {self.exec_noops!r} is only for {' and '.join(HAS_EXECUTIONS)}: "
                             f"{self.algo} writes no execution records (its value must stay 'imitate')")
        g = self.grad_clip
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not (g >= 0 and math.isfinite(g)):
            raise ValueError(f"grad_clip must be a finite number >= 0 (0: no clipping), got {g!r}")
        if self.batch_shares != "uniform":
            shares = _fractions("batch_shares", self.batch_shares, "'uniform' or ")
            self._put("batch_shares", shares)
            if self.algo not in HAS_EXECUTIONS and shares[0] != 1.0:
                raise ValueError(f"batch_shares of {self.algo} must be 'uniform' or (1, 0, 0): it writes "
                                 "no execution or outcome records")
        if self.replay_split is not None:
            split = _fractions("replay_split", self.replay_split)
            if self.batch_shares != "uniform":
                for share, frac, kind in zip(self.batch_shares, split, ("transition", "exec", "outcome")):
                    if share > 0 and frac == 0:
                        raise ValueError(f"replay_split holds no {kind} records but batch_shares samples them")
            self._put("replay_split", split)

    preset_fields = staticmethod(preset_fields)

    def as_dict(self) -> dict:
        """Every flat field and its value (what a run's config.json holds)."""
        return {name: getattr(self, name) for name in FIELDS}

    @property
    def replay_segments(self) -> tuple[int, int, int]:
        """Records held for each kind (transition, exec, outcome); every kind keeps >= 1 slot."""
        split = self.replay_split or ((0.5, 0.4, 0.1) if self.algo in HAS_EXECUTIONS else (1.0, 0.0, 0.0))
        x = max(1, int(self.replay_capacity * split[1]))
        o = max(1, int(self.replay_capacity * split[2]))
        return max(1, self.replay_capacity - x - o), x, o

    def beta_at(self, requests) -> np.ndarray:
        """The follow-the-teacher probability after ``requests`` (array) requests of a learner."""
        frac = np.clip(np.asarray(requests, np.float64) / (self.beta_decay * self.budget), 0.0, 1.0)
        return (self.beta + frac * (self.beta_end - self.beta)).astype(np.float32)

    @property
    def task_id(self) -> int:
        return T.index(self.task)

    @property
    def known_tasks(self) -> tuple[str, ...]:
        return DEFAULT_KNOWN if self.known is None else self.known

    @property
    def layout_params(self) -> W.LayoutParams:
        return W.layout_params(self.layout)

    def replace(self, **kw) -> "Config":
        """A copy with flat fields (or whole sub-configurations) replaced, validated again."""
        parts = {"preset": self.preset} | {c: getattr(self, c) for c in CONCERNS}
        return Config(**(parts | kw))

    def values(self, **kw) -> "Values":
        """This configuration's Values (its preset's for its algorithm, ``preset_values``), with
        ``kw`` overriding some; the one way to get a run's values."""
        return Values.make(**(preset_values(self.preset, self.algo) | kw))


def as_written(x) -> float:
    """The shortest decimal float that reads back as the float32 of ``x`` (a value as written)."""
    return float(str(np.float32(x)))


def same_float32(a, b) -> bool:
    """Whether two numbers are one float32 (a saved value, written as a decimal or as float32
    noise, against one given now)."""
    return a is not None and b is not None and np.float32(a) == np.float32(b)


@struct.dataclass
class Values:
    """Sweepable numbers (a pytree of float32 scalars, so they can be vmapped).

    cost_correct / cost_wrong: an instructive request on a correct / wrong decision;
    cost_evaluate: an evaluative request (one per ended execution); lr: Adam's learning rate;
    gamma: discount; margin: the max-margin lambda; eps_talk / eps_exec: epsilon-greedy rates when
    talking / executing; eps_do: chance to open the [do] gate anyway; tau: the gate's threshold
    on sigmoid(success logit); td_weight: the weight of the TD term in the fused loss (SPEC 6b: the
    relative weight of J_com; 1 is SPEC 6's plain sum); si_weight / success_weight: the
    weights of the self-imitation and success-head terms (1 is SPEC 6's plain sum).  No field has
    a default: ``Config.values()`` gives a run's (the preset table's, ``preset_values``), and
    ``Values.make`` checks a complete set."""

    cost_correct: jnp.ndarray
    cost_wrong: jnp.ndarray
    cost_evaluate: jnp.ndarray
    lr: jnp.ndarray
    gamma: jnp.ndarray
    margin: jnp.ndarray
    eps_talk: jnp.ndarray
    eps_exec: jnp.ndarray
    eps_do: jnp.ndarray
    tau: jnp.ndarray
    td_weight: jnp.ndarray
    si_weight: jnp.ndarray
    success_weight: jnp.ndarray

    def as_dict(self) -> dict:
        """{name: float} of a scalar Values, each the shortest decimal that reads back as its
        float32 (0.01, not 0.009999999776482582): how config.json and summaries print them."""
        return {f.name: as_written(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def make(cls, **kw) -> "Values":
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = set(kw) - set(fields)
        if unknown:
            raise ValueError(f"unknown values {sorted(unknown)}; allowed: {', '.join(sorted(fields))}")
        missing = [k for k in fields if k not in kw]
        if missing:
            raise ValueError(f"Values.make needs every value, missing {', '.join(missing)}; a run's values come "
                             f"from its configuration: Config(...).values(name=value, ...)")
        for k, v in kw.items():
            try:
                x = float(v)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"{k} must be a number, got {v!r}") from None
            with np.errstate(over="ignore", under="ignore"):
                v = kw[k] = float(np.float32(x))  # checked as it is stored
            if not math.isfinite(v):
                raise ValueError(f"{k} must be finite (as a float32), got {x}")
            if k.startswith("cost_") and float(v) < 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
            if k in ("eps_talk", "eps_exec", "eps_do", "tau", "gamma") and not 0 <= float(v) <= 1:
                raise ValueError(f"{k} must lie in [0, 1], got {v}")
            if k == "lr" and float(v) <= 0:
                raise ValueError(f"lr must be > 0, got {v}")
            if k in ("td_weight", "si_weight", "success_weight") and float(v) < 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
        return cls(**{k: jnp.float32(kw[k]) for k in fields})


def setting_config(setting: str, **fields) -> Config:
    """The Config of a run of ``setting`` (SETTINGS) with ``fields`` given: a field left out or
    None takes the setting's default (SETTING_DEFAULTS), else Config's; eval_every left out is the
    setting's but at most a tenth of the budget (at least 1).  What experiments/run.py builds for
    the same options, and what the figures' labels compare a run with."""
    _choice("setting", setting, SETTINGS)
    given = {k: v for k, v in fields.items() if v is not None}
    defaults = SETTING_DEFAULTS[setting]
    budget = given.get("budget", defaults.get("budget", DEFAULTS["budget"]))
    if "eval_every" not in given and isinstance(budget, int) and not isinstance(budget, bool):
        given["eval_every"] = min(defaults.get("eval_every", DEFAULTS["eval_every"]), max(budget // 10, 1))
    return Config(**({k: v for k, v in defaults.items()} | given))
