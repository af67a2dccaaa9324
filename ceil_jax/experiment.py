"""The experiment runner behind ``experiments/run.py`` (docs/usage.md): settings, run folders, progress,
outputs, checkpoints with exact resume, and adaptation from a pre-trained checkpoint.

A run folder holds config.json, metrics.csv, summary.json, curves.png, levels.png and
checkpoints/ (full resumable states in ``checkpoints/state``, light per-evaluation policy
snapshots in ``checkpoints/evals``).
"""
from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import json
import os
import platform
import shutil
import sys
import time
from collections import Counter
from importlib import metadata

import jax
import numpy as np

from . import checkpoint as CK
from . import devices as DV
from . import plotting as PL
from . import progress as PG
from . import snapshots as SN
from . import tasks as T
from . import training as TR
from . import driver as DR
from .config import (ALGOS, KERNELS, IMITATION_LOSSES, INTENTION_INPUTS, KERNEL_INITS, LEVEL_RULES, NORMS, PRESETS,
                     RHO_RULES, TEACHERS, UPDATE_UNITS, MARGIN_OVER, SUCCESS_HEADS, Config, Values, DEFAULTS, FIELDS,
                     MAX_LANES, as_written, preset_fields, preset_values, same_float32)

SETTINGS = ("scratch", "env_adapt", "task_adapt")
# what --init-reset can start afresh (the learner's own initial value) instead of carrying it over.
# Not the known set: a bake_pork policy's known set is the bake_pork tree + get_iron, which is also
# every fresh learner's (Config.known), so carrying it over or not is the same start.
INIT_RESETS = ("rho",)
ADAPT_TASKS = ("bake_beef", "smelt_silver")
# main tasks a learner can be trained on from scratch: every task with a subtask tree
# (bake_pork is the paper's; make_stick, 11 expert steps, is the quick check that learning works)
SCRATCH_TASKS = tuple(n for i, n in enumerate(T.NAMES) if T.CHILDREN[i, 0] >= 0)
# One source of defaults: the CLI's are Config's (a test checks that the command line without
# arguments builds exactly ``Config()``), but for the adaptation settings' schedule (SPEC 7).
_D = DEFAULTS
DEFAULT_BUDGET = {"scratch": _D["budget"], "env_adapt": 10_000, "task_adapt": 10_000}
DEFAULT_EVAL_EVERY = {"scratch": _D["eval_every"], "env_adapt": 1_000, "task_adapt": 1_000}
# 10K requests of adaptation are ~625 updates of ceil's default recipe: a copy every 1,000 would
# never happen, so adaptation copies every 50 (12 copies)
DEFAULT_TARGET_EVERY = {"scratch": _D["target_every"], "env_adapt": 50, "task_adapt": 50}
VALUE_FLAGS = {f.name: f.name.replace("_", "-") for f in dataclasses.fields(Values)}
METRIC_COLUMNS = ("seed",) + tuple(c for c in TR.metric_columns() if c != "lane")


def parse_pairs(items, allowed, what: str) -> dict:
    """{NAME: value} from NAME=VALUE strings (values read as Python literals, else as strings);
    ValueError naming ``what`` and the allowed names for a malformed item or an unknown name."""
    out = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        if not sep or name not in allowed:
            raise ValueError(f"{what} takes NAME=VALUE with NAME one of: {', '.join(sorted(allowed))}; got {item!r}")
        try:
            out[name] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[name] = text
    return out


def values_dict(values: Values) -> dict:
    """{name: float} of a (scalar) Values, as written (``Values.as_dict``)."""
    return values.as_dict()


def _value_differences(saved: dict, values: Values) -> dict:
    """{name: (saved, given)} of the values a saved run names that differ, as float32, from
    ``values`` (a value it predates is not compared; a file written before values were printed as
    decimals holds float32 noise, the same float32)."""
    now = values_dict(values)
    return {k: (v, now.get(k)) for k, v in (saved.get("values") or {}).items() if not same_float32(v, now.get(k))}


def _same_setting(name: str, saved, given) -> bool:
    """A run setting of config.json against the one given (a sweep's values as float32)."""
    if name == "sweep" and saved and given:
        return saved.get("name") == given.get("name") and len(saved["values"]) == len(given["values"]) and \
            all(same_float32(a, b) for a, b in zip(saved["values"], given["values"]))
    return saved == given


def parse_sweep(text: str | None, values: Values) -> dict | None:
    """``--sweep NAME=V1,V2,...`` as {"name": NAME, "values": [floats]} (each checked as a Values
    field), or None; ValueError naming what is allowed otherwise."""
    if text is None:
        return None
    name, sep, rest = text.partition("=")
    if not sep or name not in VALUE_FLAGS:
        raise ValueError(f"--sweep takes NAME=V1,V2,... with NAME one of: {', '.join(VALUE_FLAGS)}; got {text!r}")
    try:
        vals = [float(x) for x in rest.split(",")]
    except ValueError:
        raise ValueError(f"--sweep {name}=...: the values must be numbers separated by commas, got {rest!r}") from None
    for v in vals:
        Values.make(**(values_dict(values) | {name: v}))  # each checked as that field is
    if len(set(vals)) != len(vals):
        raise ValueError(f"--sweep {name}=...: each value once, got {rest!r}")
    return {"name": name, "values": [as_written(v) for v in vals]}


def setting_values(values: Values, sweep: dict | None) -> list[Values]:
    """The Values of each setting of a run: ``values`` alone, or one per swept value (their lanes:
    ``driver.lane_grid``)."""
    if not sweep:
        return [values]
    return [Values.make(**(values_dict(values) | {sweep["name"]: v})) for v in sweep["values"]]


def lane_variant(sweep: dict | None, lane: int, seeds: int) -> str:
    """The sweep label ("NAME=V") of a lane, "" without a sweep."""
    return f"{sweep['name']}={sweep['values'][lane // seeds]:g}" if sweep else ""


def _per_setting(d: dict) -> str:
    return ", ".join(f"{k} {v:,}" for k, v in d.items())


class _Help(argparse.HelpFormatter):
    """--help with each option's default appended once, where its help does not already say it:
    a switch's is 'off', an option without a default value has its help say what it is."""

    def _get_help_string(self, action):
        h = action.help or ""
        if not action.option_strings or "default:" in h or action.default is argparse.SUPPRESS:
            return h
        if action.nargs == 0:  # a switch
            return h + " (default: off)"
        if action.default is not None:
            h += " (default: %(default)s)"
        return h


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors (a bad choice or type) are one line, like the runner's own."""

    def error(self, message):
        self.exit(2, f"error: {message} (see --help)\n")


class RunError(Exception):
    """A user error: printed as one line, exit status 2, nothing on disk touched."""


class _Stopped(Exception):
    """Raised at the end of a chunk after a Ctrl-C: the run stops there (``progress.Interrupt``)."""


# what each sweepable value is (ceil_jax.config.Values)
VALUE_HELP = {
    "cost_correct": "cost of an instructive request on a correct decision",
    "cost_wrong": "cost of an instructive request on a wrong decision",
    "cost_evaluate": "cost of an evaluative request (one per ended execution)",
    "lr": "Adam's learning rate", "gamma": "discount", "margin": "the max-margin lambda",
    "eps_talk": "epsilon-greedy rate when talking", "eps_exec": "epsilon-greedy rate when executing",
    "eps_do": "chance to open the [do] gate anyway", "tau": "the [do] gate's threshold on sigmoid(success logit)",
    "td_weight": "weight of the TD term in the fused loss", "si_weight": "weight of the self-imitation term",
    "success_weight": "weight of the success head's term",
}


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


def _value_default(name: str) -> str:
    per = {preset_values(p, a)[name] for p in PRESETS for a in ALGOS}
    return _fmt(float(next(iter(per)))) if len(per) == 1 else preset_default(name)


def parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="experiments/run.py", formatter_class=_Help,
        description="Train CEIL or a baseline in the Mining world: from scratch, or adapting a pre-trained "
                    "policy (docs/usage.md; the experiments: docs/design.md, section 7).")
    ap.add_argument("--algo", choices=ALGOS, default="ceil", help="the learner (docs/design.md, section 6)")
    ap.add_argument("--teacher", choices=TEACHERS, default=None,
                    help="default: top_down from scratch, performance in the adaptation settings (the paper's)")
    ap.add_argument("--seeds", type=int, default=_D["seeds"], help="independent learners, trained in one program")
    ap.add_argument("--budget", type=int, default=None,
                    help=f"feedback requests per seed (default: {_per_setting(DEFAULT_BUDGET)})")
    ap.add_argument("--setting", choices=SETTINGS, default="scratch",
                    help="learn from scratch, or adapt an --init policy to shifted layouts (env_adapt) or to a new "
                         "main task (task_adapt)")
    ap.add_argument("--task", choices=SCRATCH_TASKS, default=None, metavar="TASK",
                    help=f"main task: for task_adapt one of {', '.join(ADAPT_TASKS)}; for scratch any task with "
                         f"subtasks ({', '.join(SCRATCH_TASKS)}); not for env_adapt (default: bake_pork, or for task_adapt "
                         "none: it needs one)")
    ap.add_argument("--init", default=None,
                    help="what an adaptation starts from: a policy file (.npz, e.g. policies/*.npz) or a "
                         "bake_pork run folder (then its snapshot is chosen by --init-success and --init-lane) "
                         "(default: none; the adaptation settings need one)")
    ap.add_argument("--init-success", type=float, default=None,
                    help="with a run folder: start from the snapshot whose unseen success is closest to this "
                         "(default: none; a run folder needs it)")
    ap.add_argument("--init-lane", type=int, default=None,
                    help="with a run folder of several seeds: the seed (lane) whose snapshot to start from "
                         "(default: the run's only lane)")
    ap.add_argument("--init-unchecked", action="store_true",
                    help="start from the --init policy even if its algorithm or teacher differ from this "
                         "run's or its success is 0 (refused otherwise: docs/design.md, section 7b)")
    ap.add_argument("--init-reset", default="", metavar="PARTS",
                    help=f"comma-separated, of {', '.join(INIT_RESETS)}: start these afresh (rho at 0, as a fresh "
                         "learner's) instead of carrying them over from the --init policy (default: none; the "
                         "parameters and known set are always carried)")
    ap.add_argument("--eval-every", type=int, default=None,
                    help="requests per seed between evaluations; each falls at the end of the first chunk that "
                         "reaches its multiple, up to --worlds x --chunk requests past it (default: the smaller of "
                         f"--budget / 10 and {_per_setting(DEFAULT_EVAL_EVERY)})")
    ap.add_argument("--eval-layouts", type=int, default=_D["eval_layouts"], help="fixed unseen layouts per evaluation")
    ap.add_argument("--checkpoint-every", type=int, default=None,
                    help="requests per seed between resumable checkpoints (default: 5 x --eval-every)")
    ap.add_argument("--out", default=None, help="run folder (default: runs/<setting>-<algo>-<teacher>)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the interrupted run in --out, given its arguments")
    ap.add_argument("--extend", default=None, metavar="RUN_FOLDER",
                    help="continue a finished scratch run folder to a larger --budget in a new --out, with its "
                         "arguments otherwise (its metrics, snapshots and final state are carried over; the "
                         "folder itself is left as it is) (default: none)")
    ap.add_argument("--key", type=int, default=0, help="PRNG seed of the whole run")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="the index of this run's first seed in --key's stream: seeds N .. N + --seeds - 1, "
                         "so that the seeds of one experiment can run as separate run folders (metrics.csv "
                         "numbers them so; the evaluation layouts are --key's whatever N)")
    ap.add_argument("--worlds", type=int, default=_D["n_worlds"], help="conversations per learner")
    ap.add_argument("--chunk", type=int, default=_D["chunk"], help="micro-steps per jitted chunk")
    ap.add_argument("--batch-size", type=int, default=None,
                    help=f"records per update (default: {preset_default('batch_size')})")
    ap.add_argument("--replay-ratio", type=float, default=None,
                    help=f"gradient samples per micro-step or request, --update-unit (default: "
                         f"{preset_default('replay_ratio')})")
    ap.add_argument("--replay-capacity", type=int, default=_D["replay_capacity"], help="records per learner")
    ap.add_argument("--kernel-init", choices=KERNEL_INITS, default=_D["kernel_init"],
                    help="the Q-network's kernel initialiser (the paper leaves it open)")
    ap.add_argument("--devices", type=int, default=None,
                    help="local devices the seeds spread over (default: all; docs/performance.md, 'Lanes over "
                         "devices')")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="CPU devices JAX starts with (default: JAX's one; applied by experiments/run.py "
                    "before JAX starts, or set CEIL_JAX_HOST_DEVICES)")
    ap.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="several processes (hosts) training one run: the address of process 0's coordinator; "
                    "with --num-processes and --process-id, applied by experiments/run.py before JAX starts "
                    "(docs/performance.md, 'Lanes over devices': several processes) (default: none, one process)")
    ap.add_argument("--num-processes", type=int, default=None,
                    help="processes of the run, with --coordinator (default: none, one process)")
    ap.add_argument("--process-id", type=int, default=None,
                    help="this process's index, 0-N-1, with --coordinator (default: none, one process)")
    ap.add_argument("--kernels", choices=KERNELS, default=_D["kernels"],
                    help="how the network's layers are computed (the same function either way)")
    ap.add_argument("--quiet", action="store_true", help="no stage lines and no live progress line")
    ap.add_argument("--set", nargs="+", default=None, metavar="FIELD=VALUE",
                    help="any Config field (docs/usage.md), applied after the options above, e.g. --set exec_cap=40 "
                         "known=\"('get_wood','make_stick')\" (default: none)")
    p = ap.add_argument_group(
        "the recipe (docs/presets.md); each option defaults to the --preset's value for the --algo")
    p.add_argument("--preset", choices=PRESETS, default="default",
                   help="'paper': the paper's recipe read literally; 'default': the measured recipe (docs/presets.md)")
    p.add_argument("--intention-input", choices=INTENTION_INPUTS, default=None,
                   help="the intention enters after the encoder only (late) or also as input planes (early) "
                        f"(default: {preset_default('intention_input')})")
    p.add_argument("--norm", choices=NORMS, default=None,
                   help=f"LayerNorm before every ReLU (default: {preset_default('norm')})")
    p.add_argument("--imitation-loss", choices=IMITATION_LOSSES, default=None,
                   help=f"the imitation loss; ce for hil and fil only (default: {preset_default('imitation_loss')})")
    p.add_argument("--beta", type=float, default=None, help="chance that a wrong talking decision is replaced "
                   "by the teacher's answer (0: follow the learner, the paper's Algorithm 1; 1: follow the teacher) "
                   f"(default: {preset_default('beta')})")
    p.add_argument("--beta-end", type=float, default=None,
                   help=f"beta at the end of its linear schedule (default: {preset_default('beta_end')})")
    p.add_argument("--beta-decay", type=float, default=None, help="fraction of the budget over which beta "
                   f"goes from --beta to --beta-end (default: {preset_default('beta_decay')})")
    p.add_argument("--td-corrected", choices=("yes", "no"), default=None,
                   help=f"whether corrected decisions enter the TD term (default: {preset_default('td_corrected')})")
    p.add_argument("--grad-clip", type=float, default=None,
                   help=f"global gradient-norm clip, 0: none (default: {preset_default('grad_clip')})")
    p.add_argument("--exec-cap-scale", type=float, default=None, metavar="K",
                   help="an execution of a subtask i ends after K x T*(i) primitive steps (default: none: what is "
                        "left of the episode's, docs/design.md, section 4)")
    p.add_argument("--batch-shares", default=None, metavar="uniform|T,X,O",
                   help="'uniform' or the fractions of transition, exec and outcome records per batch "
                        f"(default: {preset_default('batch_shares')})")
    p.add_argument("--update-unit", choices=UPDATE_UNITS, default=None,
                   help="--replay-ratio counts gradient samples per micro-step or per request "
                        f"(default: {preset_default('update_unit')})")
    p.add_argument("--success-head", choices=SUCCESS_HEADS, default=None,
                   help="whether the success head's loss trains the shared layers (shared) or the head alone "
                        f"(default: {preset_default('success_head')})")
    p.add_argument("--margin-over", choices=MARGIN_OVER, default=None,
                   help="competitors of a label in the imitation term: all other legal decisions, or the "
                        f"ones the teacher would reject (default: {preset_default('margin_over')})")
    p.add_argument("--rho-rule", choices=RHO_RULES, default=_D["rho_rule"],
                   help="what moves the performance teacher's rho: the learner's executions (docs/design.md, "
                        "section 7b) or every popped instance (the rule before it)")
    p.add_argument("--level-rule", choices=LEVEL_RULES, default=_D["level_rule"],
                   help="an utterance's level: the uttered task's distance to the root (docs/design.md, section "
                        "7b) or the stack depth (the rule before it)")
    p.add_argument("--target-every", type=int, default=None,
                   help=f"updates between target-network copies (default: {_per_setting(DEFAULT_TARGET_EVERY)})")
    g = ap.add_argument_group("sweepable values (docs/design.md, section 6)")
    for name, flag in VALUE_FLAGS.items():
        g.add_argument(f"--{flag}", dest=name, type=float, default=None,
                       help=f"{VALUE_HELP.get(name, name)} (default: {_value_default(name)})")
    g.add_argument("--sweep", default=None, metavar="NAME=V1,V2,...",
                   help="one lane per value of a sweepable value NAME (times --seeds) in the same compiled program; "
                        "seed s of every value starts from the same key; metrics.csv gains a 'sweep' column "
                        "(default: none)")
    return ap


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (np.floating, float)):
        return f"{float(v):g}"
    return ",".join(f"{x:.3g}" for x in v) if isinstance(v, tuple) else str(v)


def _shares(text):
    if text is None or text == "uniform":
        return text
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise RunError(f"--batch-shares must be 'uniform' or three comma-separated fractions, got {text!r}") from None


def build(args) -> tuple[Config, Values, dict]:
    """Config, Values and run settings from parsed arguments; RunError on bad combinations."""
    setting = args.setting
    if setting == "task_adapt" and args.task is None:
        raise RunError(f"--setting task_adapt needs --task, one of: {', '.join(ADAPT_TASKS)}")
    if setting == "task_adapt" and args.task not in ADAPT_TASKS:
        raise RunError(f"--setting task_adapt: --task must be one of {', '.join(ADAPT_TASKS)}, got {args.task!r}")
    if setting == "env_adapt" and args.task is not None:
        raise RunError("--task is not for --setting env_adapt (it continues bake_pork on shifted layouts)")
    if setting != "scratch" and args.init is None:
        raise RunError(f"--setting {setting} needs --init, a policy file or a bake_pork run folder to adapt from")
    if setting == "scratch" and args.init is not None:
        raise RunError("--init is only for the adaptation settings (env_adapt, task_adapt)")
    if args.extend is not None and setting != "scratch":
        raise RunError("--extend continues a finished scratch run; an adaptation run cannot be extended")
    if args.init_success is not None and not 0.0 < args.init_success <= 1.0:
        raise RunError(f"--init-success must lie in (0, 1] (the unseen success to match), got {args.init_success}")
    if args.init is None and (args.init_success is not None or args.init_lane is not None or args.init_unchecked):
        raise RunError("--init-success, --init-lane and --init-unchecked choose the --init policy; pass --init")
    init_reset = tuple(args.init_reset.split(",")) if args.init_reset else ()
    if set(init_reset) - set(INIT_RESETS) or len(set(init_reset)) != len(init_reset):
        raise RunError(f"--init-reset takes a comma-separated list of {', '.join(INIT_RESETS)} (each once), "
                       f"got {args.init_reset!r}")
    if init_reset and args.init is None:
        raise RunError("--init-reset says what an adaptation does not carry over from --init; pass --init")
    # an option left out takes its default; a value given is checked by its field's own rule (Config)
    teacher = ("top_down" if setting == "scratch" else "performance") if args.teacher is None else args.teacher
    budget = DEFAULT_BUDGET[setting] if args.budget is None else args.budget
    eval_every = min(DEFAULT_EVAL_EVERY[setting], max(budget // 10, 1)) if args.eval_every is None else args.eval_every
    try:
        fields = dict(algo=args.algo, teacher=teacher, task="bake_pork" if args.task is None else args.task,
                      layout="shifted" if setting == "env_adapt" else "train", seeds=args.seeds, budget=budget,
                      n_worlds=args.worlds, chunk=args.chunk, batch_size=args.batch_size,
                      replay_ratio=args.replay_ratio, replay_capacity=args.replay_capacity,
                      eval_every=eval_every, eval_layouts=args.eval_layouts,
                      learning_starts=min(_D["learning_starts"], args.replay_capacity), kernel_init=args.kernel_init,
                      preset=args.preset, intention_input=args.intention_input, norm=args.norm,
                      imitation_loss=args.imitation_loss, beta=args.beta, beta_end=args.beta_end,
                      beta_decay=args.beta_decay, grad_clip=args.grad_clip, batch_shares=_shares(args.batch_shares),
                      td_corrected=None if args.td_corrected is None else args.td_corrected == "yes",
                      target_every=DEFAULT_TARGET_EVERY[setting] if args.target_every is None else args.target_every,
                      update_unit=args.update_unit,
                      margin_over=args.margin_over, success_head=args.success_head,
                      exec_cap_scale=args.exec_cap_scale, kernels=args.kernels, devices=args.devices,
                      rho_rule=args.rho_rule, level_rule=args.level_rule)
        # --set: the Config fields without an option of their own (learning_starts follows
        # --replay-capacity unless set), resolved with the preset like the others
        free = set(FIELDS) - set(fields) | {"learning_starts"}
        config = Config(**fields | parse_pairs(args.set, free, "--set"))
        values = config.values(**{k: getattr(args, k) for k in VALUE_FLAGS if getattr(args, k) is not None})
        sweep = parse_sweep(args.sweep, values)
    except ValueError as e:
        raise RunError(str(e)) from None
    if sweep and len(sweep["values"]) * config.seeds > MAX_LANES:
        raise RunError(f"--sweep with {len(sweep['values'])} values x --seeds {config.seeds} is "
                       f"{len(sweep['values']) * config.seeds:,} lanes; at most {MAX_LANES:,} are allowed")
    if sweep and getattr(args, sweep["name"]) is not None:
        raise RunError(f"--sweep {sweep['name']}=... and --{VALUE_FLAGS[sweep['name']]} both set {sweep['name']}; "
                       "give one")
    cpus = len(jax.devices("cpu"))
    if args.host_devices is not None and args.host_devices != cpus:
        raise RunError(f"--host-devices {args.host_devices}: this process already has {cpus} CPU device(s); the "
                       "count is fixed when JAX starts (experiments/run.py applies it first; in Python set "
                       f"{DV.ENV} before importing ceil_jax)")
    wanted = tuple(x is not None for x in (args.coordinator, args.num_processes, args.process_id))
    if any(wanted) and not all(wanted):
        raise RunError("--coordinator, --num-processes and --process-id go together (several processes)")
    if all(wanted):
        try:
            DV.check_processes(args.coordinator, args.num_processes, args.process_id)
        except ValueError as e:
            raise RunError(str(e)) from None
    if all(wanted) and args.num_processes > 1 and jax.process_count() != args.num_processes:
        raise RunError(f"--num-processes {args.num_processes}: this process runs alone; experiments/run.py starts "
                       f"jax.distributed before JAX does (in Python set {DV.COORDINATOR_ENV}, {DV.PROCESSES_ENV} "
                       f"and {DV.PROCESS_ID_ENV} before importing ceil_jax)")
    if jax.process_count() > 1:
        if args.devices not in (None, len(jax.devices())):
            raise RunError(f"--devices {args.devices}: with {jax.process_count()} processes the seeds spread over all "
                           f"{len(jax.devices())} devices of the processes; leave --devices out")
    elif args.devices is not None and args.devices > len(jax.local_devices()):
        raise RunError(f"--devices {args.devices}: this process has {len(jax.local_devices())} local device(s); "
                       f"allowed: 1-{len(jax.local_devices())} (on CPU pass --host-devices {args.devices})")
    if not -2 ** 63 <= args.key < 2 ** 63:
        raise RunError(f"--key must be a 64-bit integer, got {args.key}")
    if not 0 <= args.first_seed <= 2 ** 31 - config.seeds:
        raise RunError(f"--first-seed must be an integer in 0-{2 ** 31 - config.seeds:,} (with --seeds "
                       f"{config.seeds}), got {args.first_seed}")
    ckpt_every = 5 * config.eval_every if args.checkpoint_every is None else args.checkpoint_every
    if ckpt_every <= 0:
        raise RunError(f"--checkpoint-every must be a positive integer, got {ckpt_every}")
    out = os.path.join("runs", f"{setting}-{args.algo}-{teacher}") if args.out is None else args.out
    return config, values, {"setting": setting, "out": out, "checkpoint_every": ckpt_every, "key": args.key,
                            "first_seed": args.first_seed, "extend": args.extend,
                            "init": args.init, "init_success": args.init_success, "init_lane": args.init_lane,
                            "init_unchecked": args.init_unchecked, "init_reset": init_reset, "sweep": sweep}


def _path_kind(path: str) -> str:
    return "a folder" if os.path.isdir(path) else "a file" if os.path.isfile(path) else \
        "neither a file nor a folder" if os.path.exists(path) else "missing"


def check_paths(args, opts: dict):
    """Every path an option names exists, or may be made, and is of the kind the option takes,
    checked before anything is built: --out a folder or a new one under a folder (with --resume an
    existing folder), --init a policy file or a run folder, --extend a run folder (the last two
    are read only when a run starts, not on --resume).  RunError naming the option otherwise."""
    named = [("--out", opts["out"])] + [(f, opts[k]) for f, k in (("--init", "init"), ("--extend", "extend"))
                                        if opts[k] is not None and not args.resume]
    for flag, path in named:
        if not path.strip():
            raise RunError(f"{flag} {path!r}: names no path")
    out = opts["out"]
    if args.resume and not os.path.exists(out):
        raise RunError(f"--resume: --out {out!r}: no such folder (it names the run folder to continue)")
    first = os.path.abspath(out)  # the nearest existing folder on the way must be a folder
    while not os.path.exists(first):
        first = os.path.dirname(first)
    if not os.path.isdir(first):
        where = "" if first == os.path.abspath(out) else f": {first!r}"
        raise RunError(f"--out {out!r}{where} is {_path_kind(first)}, not a folder")
    for flag, path in named[1:]:
        kind = _path_kind(path)
        if kind == "missing":
            raise RunError(f"{flag} {path!r}: no such {'file or folder' if flag == '--init' else 'folder'}")
        if kind != "a folder" and (flag == "--extend" or kind != "a file"):
            raise RunError(f"{flag} {path!r} is {kind}, not {'a policy file or ' if flag == '--init' else ''}"
                           "a run folder")


def extension(src: str, config: Config, values: Values, opts: dict) -> dict:
    """What ``--extend SRC`` continues: {'folder', 'budget'} of a finished scratch run folder whose
    arguments are this run's but for a smaller budget; RunError otherwise (before anything is
    built).  Only a schedule that does not depend on the budget can be extended: beta constant
    (``beta_decay`` is a fraction of the budget), frl's epsilon constant."""
    if not os.path.exists(os.path.join(src, "config.json")):
        raise RunError(f"--extend: {src!r} holds no run (no config.json)")
    if not os.path.exists(os.path.join(src, "summary.json")):
        raise RunError(f"--extend: the run in {src!r} has not finished (no summary.json); finish it with --resume")
    try:
        with open(os.path.join(src, "config.json")) as f:
            saved = json.load(f)
        old = saved["config"]["budget"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RunError(f"--extend: {src!r}: config.json is unreadable ({type(e).__name__}: {e})") from None
    diff = CK.config_differences(saved["config"], config)
    diff.pop("budget", None)
    diff |= _value_differences(saved, values)
    for k, default in (("setting", "scratch"), ("sweep", None), ("key", 0), ("first_seed", 0)):
        if not _same_setting(k, saved.get(k, default), opts[k]):
            diff[k] = (saved.get(k, default), opts[k])
    if diff:
        said = "; ".join(f"{k} {a!r} there, {b!r} here" for k, (a, b) in list(diff.items())[:4])
        raise RunError(f"--extend: the arguments differ from the run in {src!r} ({said}); give its arguments "
                       "(see its config.json) with a larger --budget")
    if not isinstance(old, int) or config.budget <= old:
        raise RunError(f"--extend: --budget {config.budget:,} must exceed the budget of the run in {src!r} "
                       f"({old:,} requests)")
    if config.beta_end != config.beta:
        raise RunError(f"--extend: beta decays from {config.beta} to {config.beta_end} over a fraction of the "
                       "budget, so a larger budget changes the schedule the run already followed; only a "
                       "constant beta can be extended")
    if config.algo == "frl" and config.frl_eps_end != config.frl_eps_start:
        raise RunError("--extend: frl's epsilon decays over a fraction of the budget, so a larger budget changes "
                       "the schedule the run already followed; frl cannot be extended")
    if os.path.abspath(src) == os.path.abspath(opts["out"]):
        raise RunError("--extend: --out must be a new folder (the extended run is left as it is)")
    note = cpu_note(saved.get("versions") or {}, versions())
    if note and DV.writes():
        print(note, file=sys.stderr)
    return {"folder": src, "budget": old}


VECTOR_ISAS = ("avx512f", "avx2", "avx", "sse4_2")  # x86 vector extensions, widest first


def cpu_of(cpuinfo: str) -> dict:
    """What /proc/cpuinfo's text says of the CPU: {"cpu": model name, "cpu_id": "vendor
    family/model/stepping", "cpu_vector_isa": the widest of VECTOR_ISAS it has} (None for what it
    does not say).  A run's float32 rounding, and with it its trajectory, can differ between CPUs."""
    first = {}
    for line in cpuinfo.splitlines():
        k, _, v = line.partition(":")
        first.setdefault(k.strip(), v.strip())
    parts = [first.get(k) for k in ("cpu family", "model", "stepping")]
    ident = f"{first.get('vendor_id') or '?'} {'/'.join(parts)}" if all(parts) else None
    flags = set((first.get("flags") or "").split())
    return {"cpu": first.get("model name") or None, "cpu_id": ident,
            "cpu_vector_isa": next((isa for isa in VECTOR_ISAS if isa in flags), None)}


def cpu_note(saved: dict, now: dict) -> str | None:
    """One line when a run written on one CPU (``saved``: its config.json's versions) continues on
    another (``now``; compared by ``cpu_id``, or by ``cpu_vector_isa`` where either lacks one): it
    goes on, but not bit for bit as it would have there.  None when they agree or do not say."""
    for key in ("cpu_id", "cpu_vector_isa"):
        a, b = saved.get(key), now.get(key)
        if a and b:
            if a == b:
                return None
            return (f"note: this run was started on another CPU ({saved.get('cpu')}, {saved.get('cpu_id')}, "
                    f"{saved.get('cpu_vector_isa')}) than this one ({now.get('cpu')}, {now.get('cpu_id')}, "
                    f"{now.get('cpu_vector_isa')}): from here it is not bit for bit the run it would have been there")
    return None


def versions() -> dict:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = cpu_of(f.read())
    except OSError:
        cpu = {"cpu": platform.processor() or None, "cpu_id": None, "cpu_vector_isa": None}
    out = {"python": sys.version.split()[0], "platform": platform.platform(), "machine": platform.machine(),
           "cpus": os.cpu_count(), **cpu, "device": str(jax.devices()[0])}
    for pkg in ("ceil_jax", "jax", "jaxlib", "flax", "optax", "chex", "orbax-checkpoint", "numpy", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


# --- outputs ------------------------------------------------------------------------------------

def write_metrics(out: str, rows: list[dict], sweep: dict | None = None, seeds: int | None = None,
                  first_seed: int = 0):
    """metrics.csv: METRIC_COLUMNS (the seed is ``first_seed`` + the lane), or for a sweep of
    ``seeds`` seeds per value the seed within its value and a 'sweep' column ("NAME=V") after it."""
    path = os.path.join(out, "metrics.csv")
    tmp = path + ".tmp"
    columns = METRIC_COLUMNS if not sweep else ("seed", "sweep") + METRIC_COLUMNS[1:]
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for r in rows:
            # .get: rows of a run resumed from before a column existed leave it empty
            lane = {"seed": first_seed + r["lane"]} if not sweep else {"seed": first_seed + r["lane"] % seeds,
                                                          "sweep": lane_variant(sweep, r["lane"], seeds)}
            w.writerow(lane | {k: r.get(k, "") for k in columns if k not in ("seed", "sweep")})
    os.replace(tmp, path)


def summary(run: DR.Run, compile_s: float, sweep: dict | None = None) -> dict:
    lanes = run.lanes
    per = [[r for r in run.rows if r["lane"] == l] for l in range(lanes)]
    final = [p[-1]["eval_success"] for p in per if p]
    best = [max(r["eval_success"] for r in p) for p in per if p]

    def reach(rate):
        out = []
        for p in per:
            hit = [r["requests"] for r in p if r["eval_success"] >= rate]
            out.append(hit[0] if hit else None)
        return out

    wall = run.counters["wall_s"]
    requests = DV.host(run.learner.proto.requests)
    total_req = float(requests.sum())
    stat = lambda xs: {"mean": float(np.mean(xs)), "std": float(np.std(xs)), "min": float(np.min(xs)),  # noqa: E731
                       "max": float(np.max(xs)), "per_seed": [float(x) for x in xs]} if xs else None
    updates = DV.host(run.learner.updates).astype(int)
    return {"final_success": stat(final), "best_success": stat(best),
            # success at request 0: for an adaptation run, how well its start transfers
            "start_success": stat([p[0]["eval_success"] for p in per if p and p[0]["requests"] == 0]),
            "requests_to_50": reach(0.5),
            "requests_to_70": reach(0.7), "compile_s": compile_s, "run_s": wall,
            "requests_per_s": total_req / wall if wall > 0 else None,
            "micro_steps_per_s": float(run.counters["tot_stats"][:, TR.STAT_NAMES.index("micro_steps")].sum()) / wall if wall > 0 else None,
            "updates": run.counters["updates"], "updates_per_seed": updates.tolist(),
            "target_copies_per_seed": (updates // run.config.target_every).tolist(),
            "requests": requests.tolist(),
            "sweep": None if not sweep else _sweep_summary(sweep, per, run.config.seeds, stat)}


def _sweep_summary(sweep: dict, per: list, seeds: int, stat) -> dict:
    """Final and best success and requests to 50% / 70% of each swept value's seeds."""
    out = {"name": sweep["name"], "values": sweep["values"], "per_value": {}}
    for i, v in enumerate(sweep["values"]):
        mine = [p for p in per[i * seeds:(i + 1) * seeds] if p]
        reach = lambda rate: [next((r["requests"] for r in p if r["eval_success"] >= rate), None)  # noqa: E731
                              for p in mine]
        out["per_value"][f"{sweep['name']}={v:g}"] = {
            "final_success": stat([p[-1]["eval_success"] for p in mine]),
            "best_success": stat([max(r["eval_success"] for r in p) for p in mine]),
            "requests_to_50": reach(0.5), "requests_to_70": reach(0.7)}
    return out


# --- the run --------------------------------------------------------------------------------------

def _per_seed(requests) -> str:
    """Requests per seed as a line says them: one count where the seeds agree, else min-max."""
    lo, hi = int(min(requests)), int(max(requests))
    return f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"


def interrupted_line(where: dict) -> str:
    """The one line a run stopped by Ctrl-C prints: where it was, where its last checkpoint is
    (``where``: what ``_main`` has reached; "run", "saved", "out"), and what continues it."""
    if "run" not in where:
        return "interrupted before training started; nothing was written"
    try:
        req = where["run"].requests()
        at = f"at {_per_seed(req)} requests{' per seed' if len(req) > 1 else ''}"
    except Exception:  # (stopped inside a compiled call that had taken over the state's buffers)
        at = "inside a chunk"
    if "saved" not in where:
        return (f"interrupted {at}, before the first checkpoint: nothing to resume; remove {where['out']} to start "
                "the run again")
    return f"interrupted {at}; checkpoint at {where['saved']}; continue with --resume"


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    where = {}  # what _main has reached, for the line an interrupt prints
    try:
        return _main(args, where)
    except RunError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a Ctrl-C outside the training loop, or a second one inside it
        if jax.process_count() > 1:
            raise  # (the processes of one run stop together: their collectives would wait for each other)
        print(("\n" if where.get("speaking") else "") + interrupted_line(where), file=sys.stderr)
        return 130


def _main(args, where: dict) -> int:
    t_start = time.perf_counter()
    config, values, opts = build(args)

    quiet = args.quiet or not DV.writes()  # (several processes: process 0 speaks and writes)
    where["speaking"] = not quiet

    stage = PG.stage_log(t_start)

    def log(message: str):
        if not quiet:
            stage(message)

    check_paths(args, opts)
    out = opts["out"]
    ckdir = os.path.join(out, "checkpoints", "state")
    exists = os.path.exists(os.path.join(out, "config.json"))
    extend_hint = f"pass --extend {out} with a larger --budget and a new --out"
    if args.resume:
        if not exists:
            raise RunError(f"--resume: {out!r} holds no run (no config.json)")
        saved = json.load(open(os.path.join(out, "config.json")))
        diff = CK.config_differences(saved["config"], config)
        diff |= _value_differences(saved, values)
        for k, default in (("sweep", None), ("key", 0), ("first_seed", 0), ("extend", None)):  # (a run from before a field: its default)
            if not _same_setting(k, saved.get(k, default), opts[k]):
                diff[k] = (saved.get(k, default), opts[k])
        if diff:
            said = "; ".join(f"{k} {a!r} there, {b!r} here" for k, (a, b) in list(diff.items())[:4])
            hint = f"; to continue a finished run to a larger --budget, {extend_hint}" if "budget" in diff else ""
            raise RunError(f"--resume: the arguments differ from the run in {out!r} ({said}); "
                           f"resume with the same arguments (see its config.json){hint}")
        if os.path.exists(os.path.join(out, "summary.json")):
            raise RunError(f"--resume: the run in {out!r} is complete (it has a summary.json): nothing to resume; "
                           f"to train it further, {extend_hint}")
        if not CK.steps(ckdir):
            raise RunError(f"--resume: no checkpoint in {ckdir!r}")
        resume_note = cpu_note(saved.get("versions") or {}, versions())
    elif exists or (os.path.isdir(out) and os.listdir(out)):
        raise RunError(f"{out!r} already holds a run; pass --resume to continue it or choose another --out")
    DV.barrier("ceil_jax: --out checked")  # (several processes: each has checked --out before process 0 writes)
    extend = None
    if opts["extend"] is not None and not args.resume:  # before building (compiling) anything
        extend = extension(opts["extend"], config, values, opts)
    init_path = init_info = None
    if opts["init"] is not None and not args.resume:  # before building (compiling) anything
        try:
            init_path, init_info = SN.choose(opts["init"], config, opts["init_success"], opts["init_lane"],
                                             opts["init_unchecked"])
        except SN.SnapshotError as e:
            raise RunError(str(e)) from None
    key = jax.random.PRNGKey(opts["key"])
    log(f"{config.algo}, {config.teacher} teacher, {config.task}, {config.seeds} seed(s) x {config.budget:,} requests: "
        "building the protocol (the expert's T* table: computed once, then cached on disk) and the trainer")
    sweep = opts["sweep"]
    lanes, keys = DR.lane_grid(key, setting_values(values, sweep), config.seeds, opts["first_seed"])
    run = DR.Run(config, key, lanes, keys=keys, log=log)

    def save():  # a checkpoint of the run as it is
        CK.save(ckdir, run)
        where["saved"] = _per_seed(run.requests())

    if args.resume:
        log(f"restoring the last checkpoint in {ckdir}")
        try:
            CK.restore(ckdir, run)
        except (ValueError, FileNotFoundError) as e:
            raise RunError(f"--resume: {e}") from None
        where["saved"] = _per_seed(run.requests())
        if run.finished():  # stopped while writing its outputs (it has no summary.json): they are written now
            log("the run has spent its budget: writing its outputs")
        at = run.requests().tolist()  # (several processes: a gather, so every process makes it)
        if DV.writes():
            print(f"resumed {out} at requests {at}", file=sys.stderr)
            if resume_note:
                print(resume_note, file=sys.stderr)
    elif extend:
        log(f"--extend: restoring the final checkpoint of {opts['extend']} ({extend['budget']:,} requests per seed)")
        try:
            CK.restore(os.path.join(opts["extend"], "checkpoints", "state"), run, other_budget=True)
        except (ValueError, FileNotFoundError) as e:
            raise RunError(f"--extend: {e}") from None
        if run.requests().tolist() != [extend["budget"]] * run.lanes:
            raise RunError(f"--extend: the last checkpoint of {opts['extend']!r} is at requests "
                           f"{run.requests().tolist()}, not at its budget {extend['budget']:,}")
        run.reopen()
    else:
        if init_path:
            try:
                run.learner = SN.load(run.learner, init_path, run.trainer.place, reset=opts["init_reset"])
            except SN.SnapshotError as e:
                raise RunError(str(e)) from None
    if not args.resume and DV.writes():
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "config.json"), "w") as f:
            json.dump({"config": CK.config_dict(config),
                       "values": values_dict(values), "sweep": sweep,
                       "setting": opts["setting"], "key": opts["key"], "first_seed": opts["first_seed"],
                       "checkpoint_every": opts["checkpoint_every"],
                       "init": opts["init"], "init_success": opts["init_success"], "init_lane": opts["init_lane"],
                       "init_unchecked": opts["init_unchecked"], "init_reset": list(opts["init_reset"]),
                       "init_policy": init_info,
                       "extend": opts["extend"], "extended_from": extend,
                       "versions": versions(), "argv": sys.argv}, f, indent=2)
    where.update(run=run, out=out)  # from here an interrupt leaves something in --out
    if extend:  # the source's policy snapshots, and a checkpoint to --resume from at once
        log("--extend: carrying its metrics and policy snapshots over and writing the first checkpoint")
        if DV.writes():
            shutil.copytree(os.path.join(opts["extend"], SN.FOLDER), os.path.join(out, SN.FOLDER))
            write_metrics(out, run.rows, sweep, config.seeds, opts["first_seed"])
        save()
    t0 = time.perf_counter()
    setup_s = t0 - t_start
    before = {k: run.counters.get(k, 0.0) for k in ("compile_s", "wall_s", "eval_s")}
    every = opts["checkpoint_every"]
    # time spent writing outputs, and the next checkpoint (requests of the slowest seed)
    io = {"s": 0.0, "next_ckpt": (int(run.requests().min()) // every + 1) * every}

    def on_rows(rows):  # each evaluation's policy snapshot, and metrics.csv rewritten
        t_io = time.perf_counter()
        for r in rows:
            SN.save(out, run.learner, r["lane"], r["requests"], r["eval_success"])
        if DV.writes():
            write_metrics(out, run.rows, sweep, config.seeds, opts["first_seed"])
        io["s"] += time.perf_counter() - t_io

    interrupt = PG.Interrupt(jax.process_count())

    def after_chunk(_):  # a checkpoint every checkpoint_every requests of the slowest seed
        slowest = int(run.requests().min())
        if slowest >= io["next_ckpt"] and not run.finished():
            t_io = time.perf_counter()
            save()
            io["next_ckpt"] = (slowest // every + 1) * every
            io["s"] += time.perf_counter() - t_io
        if interrupt.asked and not run.finished():
            raise _Stopped  # at a chunk's end: the state is that of a completed chunk

    def progress(p):
        if not quiet:
            print(PG.line(p), end="", file=sys.stderr, flush=True)

    # Ctrl-C stops the loop after the chunk in flight: a checkpoint of that state, then one line
    with interrupt:
        try:
            run.run(progress=progress, on_rows=on_rows, after_chunk=after_chunk)
        except _Stopped:
            if not quiet:
                print(file=sys.stderr)
            save()
            print(interrupted_line(where), file=sys.stderr)
            return 130
    io_s = io["s"]
    if not quiet:
        print(file=sys.stderr)
    log("writing the last checkpoint, metrics, summary and figures")
    t_io = time.perf_counter()
    save()
    summ = summary(run, run.counters["compile_s"], sweep)
    if not DV.writes():
        return 0
    write_metrics(out, run.rows, sweep, config.seeds, opts["first_seed"])
    PL.run_figures(out, f"{opts['setting']}: {config.algo}, {config.teacher} teacher, {config.task}")
    io_s += time.perf_counter() - t_io
    # this process's wall time, split so that the parts add up to it
    split = {"setup_s": setup_s} | {k: run.counters.get(k, 0.0) - before[k] for k in before} | {"outputs_s": io_s}
    split["train_s"] = split.pop("wall_s")
    split["total_s"] = time.perf_counter() - t_start
    split["other_s"] = split["total_s"] - sum(v for k, v in split.items() if k != "total_s")
    summ["time_this_process"] = split
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summ, f, indent=2)
    fs = summ["final_success"]
    print(f"done: final success {fs['mean']:.3f} +/- {fs['std']:.3f} over {run.lanes} "
          f"{'lanes' if sweep else 'seeds'}; outputs in {out}")
    note = PG.no_difference_note(run.rows, lanes, config.seeds, f"the {len(lanes) // config.seeds} values of "
                                 f"{sweep['name']}", "a larger --budget") if sweep else None
    if note:
        print(note, file=sys.stderr)
    return 0
