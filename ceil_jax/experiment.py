"""The experiment runner behind ``experiments/run.py`` (SPEC 7): settings, run folders, progress,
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
from importlib import metadata

import jax
import jax.numpy as jnp
import numpy as np

from . import checkpoint as CK
from . import devices as DV
from . import plotting as PL
from . import snapshots as SN
from . import tasks as T
from . import training as TR
from . import driver as DR
from .config import (ALGOS, KERNELS, IMITATION_LOSSES, INTENTION_INPUTS, KERNEL_INITS, LEVEL_RULES, NORMS, PRESETS,
                     RHO_RULES, TEACHERS, UPDATE_UNITS, MARGIN_OVER, SUCCESS_HEADS, Config, Values, DEFAULTS, FIELDS,
                     PRESET_TABLE, MAX_LANES)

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
    """{name: float} of a (scalar) Values."""
    return {k: float(getattr(values, k)) for k in VALUE_FLAGS}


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
    return {"name": name, "values": [float(np.float32(v)) for v in vals]}


def lane_values(values: Values, sweep: dict | None, seeds: int) -> list[Values]:
    """The Values of every lane: ``seeds`` lanes, or with a sweep ``seeds`` lanes per value (lane
    = value index * seeds + seed)."""
    if not sweep:
        return [values] * seeds
    base = values_dict(values)
    return [Values.make(**(base | {sweep["name"]: v})) for v in sweep["values"] for _ in range(seeds)]


def lane_variant(sweep: dict | None, lane: int, seeds: int) -> str:
    """The sweep label ("NAME=V") of a lane, "" without a sweep."""
    return f"{sweep['name']}={sweep['values'][lane // seeds]:g}" if sweep else ""


def _per_setting(d: dict) -> str:
    return ", ".join(f"{k} {v:,}" for k, v in d.items())


class _Help(argparse.HelpFormatter):
    """--help with each option's default appended once, where it has one and its help does not
    already say it."""

    def _get_help_string(self, action):
        h = action.help or ""
        if action.default not in (None, False, argparse.SUPPRESS) and "default" not in h and action.option_strings:
            h += " (default: %(default)s)"
        return h


class RunError(Exception):
    """A user error: printed as one line, exit status 2, nothing on disk touched."""


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="experiments/run.py", description="Train CEIL or a baseline in the Mining world (SPEC 7).",
        formatter_class=_Help)
    ap.add_argument("--algo", choices=ALGOS, default="ceil")
    ap.add_argument("--teacher", choices=TEACHERS, default=None,
                    help="default: top_down for scratch, performance for the adaptation settings (P)")
    ap.add_argument("--seeds", type=int, default=_D["seeds"], help="independent learners, trained in one program")
    ap.add_argument("--budget", type=int, default=None,
                    help=f"feedback requests per seed (default: {_per_setting(DEFAULT_BUDGET)})")
    ap.add_argument("--setting", choices=SETTINGS, default="scratch")
    ap.add_argument("--task", choices=SCRATCH_TASKS, default=None, metavar="TASK",
                    help=f"main task: for task_adapt one of {', '.join(ADAPT_TASKS)}; for scratch any task with "
                         f"subtasks ({', '.join(SCRATCH_TASKS)}; default bake_pork); not for env_adapt")
    ap.add_argument("--init", default=None,
                    help="what an adaptation starts from: a policy file (.npz, e.g. policies/*.npz) or a "
                         "bake_pork run folder (then its snapshot is chosen by --init-success and --init-lane)")
    ap.add_argument("--init-success", type=float, default=None,
                    help="with a run folder: start from the snapshot whose unseen success is closest to this")
    ap.add_argument("--init-lane", type=int, default=None,
                    help="with a run folder of several seeds: the seed (lane) whose snapshot to start from")
    ap.add_argument("--init-unchecked", action="store_true",
                    help="start from the --init policy even if its algorithm or teacher differ from this "
                         "run's or its success is 0 (SPEC 7b refuses both otherwise)")
    ap.add_argument("--init-reset", default="", metavar="PARTS",
                    help=f"comma-separated, of {', '.join(INIT_RESETS)}: start these afresh (rho at 0, as a fresh "
                         "learner's) instead of carrying them over from the --init policy (default: none; the "
                         "parameters and known set are always carried)")
    ap.add_argument("--eval-every", type=int, default=None, help="requests between evaluations")
    ap.add_argument("--eval-layouts", type=int, default=_D["eval_layouts"], help="fixed unseen layouts per evaluation")
    ap.add_argument("--checkpoint-every", type=int, default=None,
                    help="requests per seed between resumable checkpoints (default: 5 x --eval-every)")
    ap.add_argument("--out", default=None, help="run folder (default: runs/<setting>-<algo>-<teacher>)")
    ap.add_argument("--resume", action="store_true", help="continue the interrupted run in --out")
    ap.add_argument("--extend", default=None, metavar="RUN_FOLDER",
                    help="continue a finished scratch run folder to a larger --budget in a new --out, with its "
                         "arguments otherwise (its metrics, snapshots and final state are carried over; the "
                         "folder itself is left as it is)")
    ap.add_argument("--key", type=int, default=0, help="PRNG seed of the whole run")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="the index of this run's first seed in --key's stream: seeds N .. N + --seeds - 1, "
                         "so that the seeds of one experiment can run as separate run folders (metrics.csv "
                         "numbers them so; the evaluation layouts are --key's whatever N)")
    ap.add_argument("--worlds", type=int, default=_D["n_worlds"], help="conversations per learner")
    ap.add_argument("--chunk", type=int, default=_D["chunk"], help="micro-steps per jitted chunk")
    ap.add_argument("--batch-size", type=int, default=None, help="records per update (default: the preset's)")
    ap.add_argument("--replay-ratio", type=float, default=None,
                    help="gradient samples per micro-step (default: the preset's)")
    ap.add_argument("--replay-capacity", type=int, default=_D["replay_capacity"], help="records per learner")
    ap.add_argument("--kernel-init", choices=KERNEL_INITS, default=_D["kernel_init"],
                    help="the Q-network's kernel initialiser (the SPEC leaves it open)")
    ap.add_argument("--devices", type=int, default=None,
                    help="local devices the seeds spread over (default: all; README 'Performance')")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="CPU devices JAX starts with (default: JAX's one; applied by experiments/run.py "
                    "before JAX starts, or set CEIL_JAX_HOST_DEVICES)")
    ap.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="several processes (hosts) training one run: the address of process 0's coordinator; "
                    "with --num-processes and --process-id, applied by experiments/run.py before JAX starts "
                    "(docs/performance.md 'Multi-host')")
    ap.add_argument("--num-processes", type=int, default=None, help="processes of the run (with --coordinator)")
    ap.add_argument("--process-id", type=int, default=None, help="this process's index, 0-N-1 (with --coordinator)")
    ap.add_argument("--kernels", choices=KERNELS, default=_D["kernels"],
                    help="how the network's layers are computed (the same function either way)")
    ap.add_argument("--quiet", action="store_true", help="no live progress line")
    ap.add_argument("--set", nargs="+", default=None, metavar="FIELD=VALUE",
                    help="any Config field (docs/usage.md), applied after the options above, e.g. --set exec_cap=40 "
                         "known=\"('get_wood','make_stick')\"")
    p = ap.add_argument_group(
        "SPEC 6b options (default: the --preset's value; " + "; ".join(
            f"{name}: " + ", ".join(f"{k}={_fmt(v)}" for k, v in fields.items()) + f", lr={_lr_text(name)}"
            + "".join(f", {a} {k}={v:g}" for a, vs in _non_lr_values(name).items() for k, v in vs.items())
            + "".join(f"; {a}: " + ", ".join(f"{k}={_fmt(v)}" for k, v in vs.items())
                      for a, vs in PRESET_TABLE[name]["algo_fields"].items())
            for name, fields in ((n, p["fields"]) for n, p in PRESET_TABLE.items())) + ")")
    p.add_argument("--preset", choices=PRESETS, default="default",
                   help="'paper': SPEC 6 read literally; 'default': the measured recipe (README Results)")
    p.add_argument("--intention-input", choices=INTENTION_INPUTS, default=None)
    p.add_argument("--norm", choices=NORMS, default=None)
    p.add_argument("--imitation-loss", choices=IMITATION_LOSSES, default=None, help="hil and fil only")
    p.add_argument("--beta", type=float, default=None, help="chance that a wrong talking decision is replaced "
                   "by the teacher's answer (0: follow the learner, Algorithm 1; 1: follow the teacher)")
    p.add_argument("--beta-end", type=float, default=None, help="beta at the end of its linear schedule")
    p.add_argument("--beta-decay", type=float, default=None, help="fraction of the budget over which beta "
                   "goes from --beta to --beta-end")
    p.add_argument("--td-corrected", choices=("yes", "no"), default=None,
                   help="whether corrected decisions enter the TD term")
    p.add_argument("--grad-clip", type=float, default=None, help="global gradient-norm clip (0: none)")
    p.add_argument("--exec-cap-scale", type=float, default=None, metavar="K",
                   help="an execution of a subtask i ends after K x T*(i) primitive steps (default: none, SPEC 4: "
                   "what is left of the episode's)")
    p.add_argument("--batch-shares", default=None, metavar="uniform|T,X,O",
                   help="'uniform' or the fractions of transition, exec and outcome records per batch")
    p.add_argument("--update-unit", choices=UPDATE_UNITS, default=None,
                   help="--replay-ratio counts gradient samples per micro-step or per request")
    p.add_argument("--success-head", choices=SUCCESS_HEADS, default=None,
                   help="whether the success head's loss trains the shared layers (shared) or the head alone")
    p.add_argument("--margin-over", choices=MARGIN_OVER, default=None,
                   help="competitors of a label in the imitation term: all other legal decisions, or the "
                        "ones the teacher would reject")
    p.add_argument("--rho-rule", choices=RHO_RULES, default=_D["rho_rule"],
                   help="what moves the performance teacher's rho: the learner's executions (SPEC 7b) or every "
                        "popped instance (before 7b)")
    p.add_argument("--level-rule", choices=LEVEL_RULES, default=_D["level_rule"],
                   help="an utterance's level: the uttered task's distance to the root (SPEC 7b) or the stack "
                        "depth (before 7b)")
    p.add_argument("--target-every", type=int, default=None,
                   help=f"updates between target-network copies (default: {_per_setting(DEFAULT_TARGET_EVERY)})")
    g = ap.add_argument_group("sweepable values (SPEC 6 defaults; lr and PRESET_VALUES: the preset's, see above)")
    for name, flag in VALUE_FLAGS.items():
        g.add_argument(f"--{flag}", dest=name, type=float, default=None)
    g.add_argument("--sweep", default=None, metavar="NAME=V1,V2,...",
                   help="one lane per value of a sweepable value NAME (times --seeds) in the same compiled program; "
                        "seed s of every value starts from the same key; metrics.csv gains a 'sweep' column")
    return ap


def _fmt(v):
    return ",".join(f"{x:g}" for x in v) if isinstance(v, tuple) else (f"{v:g}" if isinstance(v, float) else str(v))


def _non_lr_values(preset):
    """{algo: the preset's Values other than lr} for the algorithms that have some."""
    out = {a: {k: v for k, v in vs.items() if k != "lr"} for a, vs in PRESET_TABLE[preset]["values"].items()}
    return {a: vs for a, vs in out.items() if vs}


def _lr_text(preset):
    lrs = {a: vs["lr"] for a, vs in PRESET_TABLE[preset]["values"].items()}
    if len(set(lrs.values())) == 1:
        return f"{next(iter(lrs.values())):g}"
    return " ".join(f"{a} {v:g}" for a, v in lrs.items())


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
    if setting != "scratch" and not args.init:
        raise RunError(f"--setting {setting} needs --init, a bake_pork run folder to adapt from")
    if setting == "scratch" and args.init:
        raise RunError("--init is only for the adaptation settings (env_adapt, task_adapt)")
    if args.extend is not None and setting != "scratch":
        raise RunError("--extend continues a finished scratch run; an adaptation run cannot be extended")
    if args.init_success is not None and not 0.0 < args.init_success <= 1.0:
        raise RunError(f"--init-success must lie in (0, 1] (the unseen success to match), got {args.init_success}")
    if not args.init and (args.init_success is not None or args.init_lane is not None or args.init_unchecked):
        raise RunError("--init-success, --init-lane and --init-unchecked choose the --init policy; pass --init")
    init_reset = tuple(x for x in args.init_reset.split(",") if x)
    if set(init_reset) - set(INIT_RESETS) or len(set(init_reset)) != len(init_reset):
        raise RunError(f"--init-reset takes a comma-separated list of {', '.join(INIT_RESETS)} (each once), "
                       f"got {args.init_reset!r}")
    if init_reset and not args.init:
        raise RunError("--init-reset says what an adaptation does not carry over from --init; pass --init")
    teacher = args.teacher or ("top_down" if setting == "scratch" else "performance")
    budget = DEFAULT_BUDGET[setting] if args.budget is None else args.budget
    eval_every = args.eval_every or min(DEFAULT_EVAL_EVERY[setting], max(budget // 10, 1))
    try:
        fields = dict(algo=args.algo, teacher=teacher, task=args.task or "bake_pork",
                      layout="shifted" if setting == "env_adapt" else "train", seeds=args.seeds, budget=budget,
                      n_worlds=args.worlds, chunk=args.chunk, batch_size=args.batch_size,
                      replay_ratio=args.replay_ratio, replay_capacity=args.replay_capacity,
                      eval_every=eval_every, eval_layouts=args.eval_layouts,
                      learning_starts=min(_D["learning_starts"], args.replay_capacity), kernel_init=args.kernel_init,
                      preset=args.preset, intention_input=args.intention_input, norm=args.norm,
                      imitation_loss=args.imitation_loss, beta=args.beta, beta_end=args.beta_end,
                      beta_decay=args.beta_decay, grad_clip=args.grad_clip, batch_shares=_shares(args.batch_shares),
                      td_corrected=None if args.td_corrected is None else args.td_corrected == "yes",
                      target_every=args.target_every or DEFAULT_TARGET_EVERY[setting], update_unit=args.update_unit,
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
    ckpt_every = args.checkpoint_every or 5 * eval_every
    if ckpt_every <= 0:
        raise RunError("--checkpoint-every must be positive")
    out = args.out or os.path.join("runs", f"{setting}-{args.algo}-{teacher}")
    return config, values, {"setting": setting, "out": out, "checkpoint_every": ckpt_every, "key": args.key,
                            "first_seed": args.first_seed, "extend": args.extend,
                            "init": args.init, "init_success": args.init_success, "init_lane": args.init_lane,
                            "init_unchecked": args.init_unchecked, "init_reset": init_reset, "sweep": sweep}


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
    now = values_dict(values)
    diff |= {k: (v, now.get(k)) for k, v in (saved.get("values") or {}).items() if v != now.get(k)}
    for k, default in (("setting", "scratch"), ("sweep", None), ("key", 0), ("first_seed", 0)):
        if saved.get(k, default) != opts[k]:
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

def _progress_line(p: dict, t0: float) -> str:
    req = p["requests"]
    ev = " ".join("-" if e is None else f"{e:.2f}" for e in p["eval_success"])
    rate = p["requests_per_s"]
    eta = p["eta_s"]
    eta_s = "?" if eta != eta else time.strftime("%H:%M:%S", time.gmtime(eta))
    return (f"\rrequests {min(req):,}-{max(req):,} / {p['budget']:,}  "
            f"{'?' if rate != rate else f'{rate:,.0f}'} req/s  eval success [{ev}]  ETA {eta_s}  ")


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return _main(args)
    except RunError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _main(args) -> int:
    t_start = time.perf_counter()
    config, values, opts = build(args)

    quiet = args.quiet or not DV.writes()  # (several processes: process 0 speaks and writes)

    def log(message: str):
        if not quiet:
            print(f"\r[{time.perf_counter() - t_start:7.1f} s] {message}", file=sys.stderr, flush=True)

    out = opts["out"]
    ckdir = os.path.join(out, "checkpoints", "state")
    exists = os.path.exists(os.path.join(out, "config.json"))
    if args.resume:
        if not exists:
            raise RunError(f"--resume: {out!r} holds no run (no config.json)")
        saved = json.load(open(os.path.join(out, "config.json")))
        diff = CK.config_differences(saved["config"], config)
        now = values_dict(values)  # the values a saved run names (a field it predates is not compared)
        diff |= {k: (v, now.get(k)) for k, v in (saved.get("values") or {}).items() if v != now.get(k)}
        for k, default in (("sweep", None), ("key", 0), ("first_seed", 0), ("extend", None)):  # (a run from before a field: its default)
            if saved.get(k, default) != opts[k]:
                diff[k] = (saved.get(k, default), opts[k])
        if diff:
            said = "; ".join(f"{k} {a!r} there, {b!r} here" for k, (a, b) in list(diff.items())[:4])
            raise RunError(f"--resume: the arguments differ from the run in {out!r} ({said}); "
                           "resume with the same arguments (see its config.json)")
        if not CK.steps(ckdir):
            raise RunError(f"--resume: no checkpoint in {ckdir!r}")
        resume_note = cpu_note(saved.get("versions") or {}, versions())
    elif exists or (os.path.isdir(out) and os.listdir(out)):
        raise RunError(f"{out!r} already holds a run; pass --resume to continue it or choose another --out")
    first = os.path.abspath(out)  # the nearest existing folder on the way must be a folder
    while not os.path.exists(first):
        first = os.path.dirname(first)
    if not os.path.isdir(first):
        raise RunError(f"--out {out!r}: {first!r} is a file, not a folder")
    DV.barrier("ceil_jax: --out checked")  # (several processes: each has checked --out before process 0 writes)
    extend = None
    if opts["extend"] and not args.resume:  # before building (compiling) anything
        extend = extension(opts["extend"], config, values, opts)
    init_path = init_info = None
    if opts["init"] and not args.resume:  # before building (compiling) anything
        try:
            init_path, init_info = SN.choose(opts["init"], config, opts["init_success"], opts["init_lane"],
                                             opts["init_unchecked"])
        except SN.SnapshotError as e:
            raise RunError(str(e)) from None
    key = jax.random.PRNGKey(opts["key"])
    log(f"{config.algo}, {config.teacher} teacher, {config.task}, {config.seeds} seed(s) x {config.budget:,} requests: "
        "building the protocol (the expert's T* table: computed once, then cached on disk) and the trainer")
    sweep = opts["sweep"]
    lanes = lane_values(values, sweep, config.seeds)  # lane = value index * seeds + seed
    seed_keys = DR.lane_keys(key, config.seeds, opts["first_seed"])
    keys = jnp.concatenate([seed_keys] * (len(lanes) // config.seeds))
    run = DR.Run(config, key, lanes, keys=keys, log=log)
    if args.resume:
        try:
            CK.restore(ckdir, run)
        except (ValueError, FileNotFoundError) as e:
            raise RunError(f"--resume: {e}") from None
        if run.finished():
            raise RunError(f"--resume: the run in {out!r} is complete (requests {run.requests().tolist()}); "
                           "nothing to resume")
        at = run.requests().tolist()  # (several processes: a gather, so every process makes it)
        if DV.writes():
            print(f"resumed {out} at requests {at}", file=sys.stderr)
            if resume_note:
                print(resume_note, file=sys.stderr)
    elif extend:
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
    if extend:  # the source's policy snapshots, and a checkpoint to --resume from at once
        if DV.writes():
            shutil.copytree(os.path.join(opts["extend"], SN.FOLDER), os.path.join(out, SN.FOLDER))
            write_metrics(out, run.rows, sweep, config.seeds, opts["first_seed"])
        CK.save(ckdir, run)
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

    def after_chunk(_):  # a checkpoint every checkpoint_every requests of the slowest seed
        slowest = int(run.requests().min())
        if slowest >= io["next_ckpt"] and not run.finished():
            t_io = time.perf_counter()
            CK.save(ckdir, run)
            io["next_ckpt"] = (slowest // every + 1) * every
            io["s"] += time.perf_counter() - t_io

    def progress(p):
        if not quiet:
            print(_progress_line(p, t0), end="", file=sys.stderr, flush=True)

    run.run(progress=progress, on_rows=on_rows, after_chunk=after_chunk)
    io_s = io["s"]
    if not quiet:
        print(file=sys.stderr)
    log("writing the last checkpoint, metrics, summary and figures")
    t_io = time.perf_counter()
    CK.save(ckdir, run)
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
    return 0
