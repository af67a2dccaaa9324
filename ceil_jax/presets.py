"""The presets (SPEC 6b): one table, the only home of every default a preset sets, and SPEC 6's
numbers every preset starts from.  ``config.Config`` resolves its fields left None here, and
``Config.values()`` takes its Values from here (docs/presets.md gives the measurements behind
every value of the default preset)."""
from __future__ import annotations

from .concerns import ALGO_DO_RULE
from .network import PAPER_ENCODER

ALGOS = ("ceil", "ahil", "hil", "fil", "frl")
# The paper's learning rates (P): 5e-5 for ceil and ahil, 1e-4 for the imitation baselines;
# frl is not given one and uses 1e-4 as well.
PAPER_LR = {"ceil": 5e-5, "ahil": 5e-5, "hil": 1e-4, "fil": 1e-4, "frl": 1e-4}

# SPEC 6's numbers, the Values every preset starts from (P: the paper's): costs 0.01 / 0.05 / 0.2
# (P), gamma 0.99, lambda 0.8 (DQfD's margin), eps_talk 0.05, eps_exec 0.03, eps_do 0.03, tau 0.5,
# and the fused loss's plain sum (every weight 1); each preset adds its learning rates.
SPEC_VALUES = dict(cost_correct=0.01, cost_wrong=0.05, cost_evaluate=0.2, gamma=0.99, margin=0.8, eps_talk=0.05,
                   eps_exec=0.03, eps_do=0.03, tau=0.5, td_weight=1.0, si_weight=1.0, success_weight=1.0)

# Presets (SPEC 6b), one table and the only home of every default: for each preset, the values that
# fields left None at construction take (``fields``, per algorithm ``algo_fields`` on top, and per
# (algorithm, do_rule) ``rule_fields`` on top of those: J_com's own head belongs to ceil's argmax
# rule, and ceil run with section 6's gate to compare takes the fields without it), and
# every ``Values`` number per algorithm (``values``: SPEC_VALUES with the preset's learning rate and
# others; ``Values`` itself has no defaults, a run's come from ``Config.values()``).  "paper" is SPEC 6
# read literally (Algorithm 1 follows the learner, the intention enters after the encoder, no
# normalisation, uniform replay, the paper's rates); "default" is the measured recipe
# (docs/presets.md gives the measurements behind every value).
#
# Why the default preset's per-algorithm values (docs/presets.md):
# - ceil and ahil batches hold as many transitions as the others' (128) plus 32 execution records
#   and 32 outcomes, with the updates per request unchanged (12 / 192 = 8 / 128): with 64
#   transitions a batch the moves were not learned within 80K requests.  Their success head reads
#   the shared features without training them: its cross-entropy through the shared layers held
#   the moves' Q-values collapsed.
# - td_weight: at 1 ceil's primitive Q-values stay collapsed, all moves equal, and it never learns
#   to walk; at 0.1 it walks on the teacher's states, but its greedy test-time walk falls into
#   two-move loops (78% of moves undo the previous one) and solves no unseen layout by 200K
#   requests; at 0.03 it solved 0.17 at 140K, as fast as without TD (td_weight 0: 0.13).
# - si_weight: at 1 (its labels are the learner's own moves) the moves stay collapsed; at 0.1
#   ceil walks.
# - eps_do, tau: at eps_do 0.03 an exploratory [do] comes about once per 33 talking decisions and
#   ends most training episodes (0.04-0.16 succeeded); at 0.003 with tau 0.9 the gate's
#   executions succeed ~95% of the time and so do 0.6-0.8 of the training episodes.
_GATED_FIELDS = dict(batch_size=192, replay_ratio=12.0, batch_shares=(2 / 3, 1 / 6, 1 / 6), margin_over="wrong",
                     success_head="detached")
# - SPEC 7c's recipe (ceil and ahil; docs/presets.md, results.md sessions 31-35, the get_coal proxy,
#   2 seeds x 120K): hindsight labels judged by the outcome, from a tenth of the episodes that are
#   the learner's own greedy executions of the main task (calibrated: the estimate at the start
#   states within 0.05 of the greedy success from them, where the teacher's judge was a quarter
#   to an eighth of it), on a 2,000-record outcome ring (the last ~30K requests' labels: the whole
#   history lagged a rising success); ceil's [do] against the talk decided by J_com's own head
#   (the margin's lift kept [do] out of a shared argmax), regressed on the return its episode
#   paid (TD's bootstrap overrated the talk on one seed).  tau is the mask's threshold: at 0.3 the
#   root executed in most episodes, level IV 0.27 / 0.33 of the utterances at 120K and 0.24 / 0.26
#   cost an episode, at 0.5 0.08 / 0.10 and 0.39 / 0.38, at 0.07-0.08 less unseen success (0.47 /
#   0.40 against 0.54 / 0.48; hil 0.56 / 0.49 at 0.51 cost); ahil's gate takes the same threshold,
#   so that the two differ only by J_com.
_GATE = {"eps_do": 0.003, "tau": 0.3}
_HINDSIGHT = dict(hindsight_judge="outcome", own_episodes=0.1, own_mode="execute", replay_split=(0.5, 0.498, 0.002))
# SPEC 7c's fields as the SPEC writes them: J_com's values are Q's own, a hindsight label counts a
# greedy decision the teacher accepts as no mistake, no episode is the learner's own, ReLU.
_SPEC7C_AS_WRITTEN = dict(jcom="shared", jcom_target="td", hindsight_judge="teacher", own_episodes=0.0,
                          own_mode="talk", replay_split=None)
# - encoder, activation (issue 48; docs/presets.md, results.md sessions 31-35): the paper's
#   convolutions without the 96 and 128 ones, a quarter of the arithmetic ((16, 32, 64, 64): 1.76
#   of 7.28 forward MFLOP), learnt bake_pork as fast per request (hil, top-down, 2 seeds x 300K;
#   hil, performance teacher, 4 x 600K: seeds 1 and 2 at 0.85 / 0.79, the paper's shape 0.78 /
#   0.82), but lost seed 0 (0.03; the paper's shape 0.84): its last convolution silent under
#   get_wood alone.  Leaky ReLU (slope 0.01) keeps a gradient through such units: the same four
#   seeds, shape and key reached 0.83 / 0.80 / 0.73 / 0.00 at 540K (seed 3 fails at either shape
#   and either activation).
CHEAP_ENCODER = (16, 32, 64, 64)
PRESET_TABLE = {
    "paper": {
        "fields": dict(intention_input="late", norm="none", imitation_loss="margin", beta=0.0, beta_end=0.0,
                       beta_decay=1.0, td_corrected=True, grad_clip=0.0, batch_shares="uniform", replay_ratio=2.0,
                       update_unit="micro_step", margin_over="all", batch_size=128, success_head="shared",
                       encoder=PAPER_ENCODER, activation="relu") | _SPEC7C_AS_WRITTEN,
        "algo_fields": {},
        "rule_fields": {},
        "values": {a: SPEC_VALUES | {"lr": PAPER_LR[a]} for a in ALGOS},
    },
    "default": {
        "fields": dict(intention_input="early", norm="layer", imitation_loss="margin", beta=1.0, beta_end=1.0,
                       beta_decay=1.0, td_corrected=False, grad_clip=10.0, batch_shares="uniform", replay_ratio=8.0,
                       update_unit="request", margin_over="all", batch_size=128, success_head="shared",
                       encoder=CHEAP_ENCODER, activation="leaky_relu") | _SPEC7C_AS_WRITTEN,
        "algo_fields": {"ceil": _GATED_FIELDS | _HINDSIGHT, "ahil": _GATED_FIELDS | _HINDSIGHT},
        "rule_fields": {("ceil", "argmax"): dict(jcom="head", jcom_target="mc")},
        "values": {a: SPEC_VALUES | {"lr": 1e-3} for a in ALGOS}
                  | {"ceil": SPEC_VALUES | {"lr": 1e-3, "td_weight": 0.03, "si_weight": 0.1} | _GATE,
                     "ahil": SPEC_VALUES | {"lr": 1e-3, "si_weight": 0.1} | _GATE},
    },
}
PRESETS = ("default", "paper")
assert set(PRESETS) == set(PRESET_TABLE)


def preset_fields(preset: str, algo: str, do_rule: str | None = None) -> dict:
    """The values that ``preset`` gives its fields for ``algo`` deciding [do] by ``do_rule``
    (None: the algorithm's own, ``ALGO_DO_RULE``): the preset's ``fields``, its ``algo_fields``
    for the algorithm on top, and its ``rule_fields`` for (algorithm, rule) on top of those."""
    p = PRESET_TABLE[preset]
    rule = ALGO_DO_RULE[algo] if do_rule is None else do_rule
    return p["fields"] | p["algo_fields"].get(algo, {}) | p["rule_fields"].get((algo, rule), {})


def preset_values(preset: str, algo: str) -> dict:
    """Every ``Values`` number that ``preset`` gives ``algo`` ({name: float})."""
    return dict(PRESET_TABLE[preset]["values"][algo])
