"""The options of ``experiments/run.py`` that set a Config or a Values field (issue 47): one table,
``FIELD_FLAGS``, of each field's flag (``--field-name`` unless the row spells it), its help and
how it parses, iterated to build those options (``add_field_options``) and to read them back into
Config fields (``field_values``); the Values options likewise (``VALUE_HELP``).  An option's
type is its field's, its choices the concern's tuple, and the default its help shows comes from
the preset table, ``config.SETTING_DEFAULTS`` or ``config.DEFAULTS`` (``default_text``), never
typed here.  The options that set no field are ``cli.py``'s."""
from __future__ import annotations

import dataclasses
from collections import Counter
from typing import Callable, NamedTuple

import numpy as np

from . import tasks as T
from .config import (ALGOS, CONCERNS, DEFAULTS, FIELD_CONCERN, IMITATION_LOSSES, INTENTION_INPUTS, KERNEL_INITS,
                     KERNELS, LEVEL_RULES, MARGIN_OVER, NORMS, PRESETS, RHO_RULES, SETTING_DEFAULTS, SETTINGS,
                     SUCCESS_HEADS, TEACHERS, UPDATE_UNITS, Values, preset_fields, preset_values)
from .run_folder import RunError

ADAPT_TASKS = ("bake_beef", "smelt_silver")
# main tasks a learner can be trained on from scratch: every task with a subtask tree
# (bake_pork is the paper's; make_stick, 11 expert steps, is the quick check that learning works)
SCRATCH_TASKS = tuple(n for i, n in enumerate(T.NAMES) if T.CHILDREN[i, 0] >= 0)
VALUE_FLAGS = {f.name: f.name.replace("_", "-") for f in dataclasses.fields(Values)}


def setting_defaults(name: str) -> dict:
    """{setting: the default of field ``name`` there} (config.SETTING_DEFAULTS, else Config's)."""
    return {s: SETTING_DEFAULTS[s].get(name, DEFAULTS[name]) for s in SETTINGS}


def per_setting(name: str) -> str:
    return ", ".join(f"{k} {v:,}" for k, v in setting_defaults(name).items())


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (np.floating, float)):
        return f"{float(v):g}"
    return ",".join(f"{x:.3g}" for x in v) if isinstance(v, tuple) else str(v)


def _by_algo(per: dict) -> str:
    """'V' where every algorithm has the value V, else 'ceil/ahil V, others W'."""
    texts = {a: _fmt(v) for a, v in per.items()}
    common = Counter(texts.values()).most_common(1)[0][0]
    odd = {}
    for a, t in texts.items():
        if t != common:
            odd.setdefault(t, []).append(a)
    return "".join(f"{'/'.join(algos)} {t}, " for t, algos in odd.items()) + ("others " if odd else "") + common


def preset_default(name: str) -> str:
    """The default of an option that the --preset sets (a Config field of the preset table, or a
    Values field), as --help shows it: "the preset's: V under default, W under paper"."""
    per = {p: _by_algo({a: preset_values(p, a)[name] if name in VALUE_FLAGS else preset_fields(p, a)[name]
                        for a in ALGOS}) for p in PRESETS}
    if len(set(per.values())) == 1:
        return f"the preset's: {next(iter(per.values()))} under every preset"
    return "the preset's: " + "; ".join(f"{v} under {p}" for p, v in per.items())


def _shares(text):
    if text == "uniform":
        return text
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise RunError(f"--batch-shares must be 'uniform' or three comma-separated fractions, got {text!r}") from None


class Flag(NamedTuple):
    """How a Config field is set from the command line."""
    help: str
    flag: str | None = None  # its spelling where it is not --field-name
    choices: tuple | None = None  # the allowed texts (the concern's tuple); else the field's type parses
    metavar: str | None = None
    default: str | None = None  # --help's default where no table holds it (the option's default is then None)
    read: Callable | None = None  # text -> the field's value, for a field whose type does not parse it


# The help groups of experiments/run.py, in order (the options of "start" and "other" set no field).
GROUPS = {"run": "what to run: the learner, teacher, task, schedule and keys (docs/design.md, sections 6-7)",
          "start": "an adaptation's start, and the run folder",
          "machine": "how it computes: sizes, devices, processes (docs/performance.md)",
          "recipe": "the recipe (docs/presets.md); each option defaults to the --preset's value for the --algo",
          "values": "sweepable values (docs/design.md, section 6)",
          "other": "every Config field without an option of its own"}
FIELD_FLAGS = {
    "run": {
        "algo": Flag("the learner (docs/design.md, section 6)", choices=ALGOS),
        "teacher": Flag("default: top_down from scratch, performance in the adaptation settings (the paper's)",
                        choices=TEACHERS),
        "seeds": Flag("independent learners, trained in one program"),
        "budget": Flag("feedback requests per seed"),
        "task": Flag(f"main task: for task_adapt one of {', '.join(ADAPT_TASKS)}; for scratch any task with subtasks "
                     f"({', '.join(SCRATCH_TASKS)}); not for env_adapt", choices=SCRATCH_TASKS, metavar="TASK",
                     default=f"{DEFAULTS['task']}, or for task_adapt none: it needs one"),
        "eval_every": Flag("requests per seed between evaluations; each falls at the end of the first chunk that "
                           "reaches its multiple, up to --worlds x --chunk requests past it",
                           default=f"the smaller of --budget / 10 and {per_setting('eval_every')}"),
        "eval_layouts": Flag("fixed unseen layouts per evaluation"),
    },
    "machine": {
        "n_worlds": Flag("conversations per learner", flag="--worlds"),
        "chunk": Flag("micro-steps per jitted chunk"),
        "batch_size": Flag("records per update"),
        "replay_ratio": Flag("gradient samples per micro-step or request, --update-unit"),
        "replay_capacity": Flag("records per learner"),
        "kernel_init": Flag("the Q-network's kernel initialiser (the paper leaves it open)", choices=KERNEL_INITS),
        "devices": Flag("local devices the seeds spread over",
                        default="all; docs/performance.md, 'Lanes over devices'"),
        "kernels": Flag("how the network's layers are computed (the same function either way)", choices=KERNELS),
    },
    "recipe": {
        "preset": Flag("'paper': the paper's recipe read literally; 'default': the measured recipe (docs/presets.md)",
                       choices=PRESETS),
        "intention_input": Flag("the intention enters after the encoder only (late) or also as input planes (early)",
                                choices=INTENTION_INPUTS),
        "norm": Flag("LayerNorm before every ReLU", choices=NORMS),
        "imitation_loss": Flag("the imitation loss; ce for hil and fil only", choices=IMITATION_LOSSES),
        "beta": Flag("chance that a wrong talking decision is replaced by the teacher's answer (0: follow the "
                     "learner, the paper's Algorithm 1; 1: follow the teacher)"),
        "beta_end": Flag("beta at the end of its linear schedule"),
        "beta_decay": Flag("fraction of the budget over which beta goes from --beta to --beta-end"),
        "td_corrected": Flag("whether corrected decisions enter the TD term", choices=("yes", "no"),
                             read=lambda text: text == "yes"),
        "grad_clip": Flag("global gradient-norm clip, 0: none"),
        "exec_cap_scale": Flag("an execution of a subtask i ends after K x T*(i) primitive steps", metavar="K",
                               default="none: what is left of the episode's, docs/design.md, section 4"),
        "batch_shares": Flag("'uniform' or the fractions of transition, exec and outcome records per batch",
                             metavar="uniform|T,X,O", read=_shares),
        "update_unit": Flag("--replay-ratio counts gradient samples per micro-step or per request",
                            choices=UPDATE_UNITS),
        "success_head": Flag("whether the success head's loss trains the shared layers (shared) or the head alone",
                             choices=SUCCESS_HEADS),
        "margin_over": Flag("competitors of a label in the imitation term: all other legal decisions, or the ones the "
                            "teacher would reject", choices=MARGIN_OVER),
        "rho_rule": Flag("what moves the performance teacher's rho: the learner's executions (docs/design.md, section "
                         "7b) or every popped instance (the rule before it)", choices=RHO_RULES),
        "level_rule": Flag("an utterance's level: the uttered task's distance to the root (docs/design.md, section 7b) "
                           "or the stack depth (the rule before it)", choices=LEVEL_RULES),
        "target_every": Flag("updates between target-network copies"),
    },
}
FLAGS = {name: row for rows in FIELD_FLAGS.values() for name, row in rows.items()}  # field -> its row
assert len(FLAGS) == sum(map(len, FIELD_FLAGS.values())), "a field with two flags"

# what each sweepable value is (ceil_jax.config.Values)
VALUE_HELP = {
    "cost_correct": "cost of an instructive request on a correct decision",
    "cost_wrong": "cost of an instructive request on a wrong decision",
    "cost_evaluate": "cost of an evaluative request (one per ended execution)",
    "lr": "Adam's learning rate", "gamma": "discount", "margin": "the max-margin lambda",
    "eps_talk": "epsilon-greedy rate when talking", "eps_exec": "epsilon-greedy rate when executing",
    "eps_do": "chance to take [do] anyway where it is legal (exploration; ceil's do_explore 'open' only lets it "
              "into the argmax)",
    "tau": "the execution classifier's threshold on sigmoid(success logit): ceil's mask, ahil's gate",
    "td_weight": "weight of the TD term in the fused loss", "si_weight": "weight of the self-imitation term",
    "success_weight": "weight of the success head's term",
}


def flag_of(name: str) -> str:
    return FLAGS[name].flag or "--" + name.replace("_", "-")


def dest_of(name: str) -> str:
    """The attribute of the parsed arguments that field ``name``'s option fills."""
    return flag_of(name)[2:].replace("-", "_")


def _field_type(name: str):
    """int or float, the type of field ``name`` (its annotation: ``int``, ``float | None``, ...)."""
    field = next(f for f in dataclasses.fields(CONCERNS[FIELD_CONCERN[name]]) if f.name == name)
    kind = str(field.type).split(" | ")[0]
    assert kind in ("int", "float"), f"{name}: a {field.type} field's row needs choices or read"
    return {"int": int, "float": float}[kind]


def _by_setting(name: str) -> bool:
    return any(name in d for d in SETTING_DEFAULTS.values())


def option_default(name: str):
    """The option's own default: Config's, or None where the setting or the preset decides."""
    row = FLAGS[name]
    return None if row.default is not None or DEFAULTS[name] is None or _by_setting(name) else DEFAULTS[name]


def default_text(name: str) -> str | None:
    """The default --help shows for field ``name``'s option (None: the option's own default)."""
    row = FLAGS[name]
    if row.default is not None:
        return row.default
    if DEFAULTS[name] is None:
        return preset_default(name)
    return per_setting(name) if _by_setting(name) else None


def add_field_options(groups: dict):
    """One option per row of FIELD_FLAGS, in its group (``groups``: GROUPS key -> argparse group)."""
    for key, rows in FIELD_FLAGS.items():
        for name, row in rows.items():
            kw = {"choices": row.choices} if row.choices else {} if row.read else {"type": _field_type(name)}
            text = None if "default:" in row.help else default_text(name)  # (a help may say its own)
            helps = row.help if text is None else f"{row.help} (default: {text})"
            groups[key].add_argument(flag_of(name), default=option_default(name), metavar=row.metavar, help=helps,
                                     **kw)


def field_values(args) -> dict:
    """{field: value} of every FIELD_FLAGS option (None where it was left out)."""
    out = {}
    for name, row in FLAGS.items():
        text = getattr(args, dest_of(name))
        out[name] = row.read(text) if row.read and text is not None else text
    return out


def _value_default(name: str) -> str:
    per = {preset_values(p, a)[name] for p in PRESETS for a in ALGOS}
    return _fmt(float(next(iter(per)))) if len(per) == 1 else preset_default(name)


def add_value_options(group):
    """One option per Values field (default: the preset's)."""
    for name, flag in VALUE_FLAGS.items():
        group.add_argument(f"--{flag}", dest=name, type=float, default=None,
                           help=f"{VALUE_HELP.get(name, name)} (default: {_value_default(name)})")
