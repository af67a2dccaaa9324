"""The command line of ``experiments/run.py`` (docs/usage.md): its options (those that set a
Config or Values field generated from the table of ``cli_flags``, the others below), their help
(each with its default, from the preset table and ``config.SETTING_DEFAULTS``), and ``build``,
which turns parsed options into a Config, its Values and the run's settings, refusing bad
combinations before anything is built (``run_folder.RunError``, one line)."""
from __future__ import annotations

import argparse
import ast
import os

import jax

from . import cli_flags as F
from . import devices as DV
from .cli_flags import ADAPT_TASKS, VALUE_FLAGS
from .config import DEFAULTS, FIELDS, MAX_LANES, SETTINGS, Config, Values, as_written, setting_config
from .run_folder import RunError

# what --init-reset can start afresh (the learner's own initial value) instead of carrying it over.
# Not the known set: a bake_pork policy's known set is the bake_pork tree + get_iron, which is also
# every fresh learner's (Config.known), so carrying it over or not is the same start.
INIT_RESETS = ("rho",)
# One source of defaults: the CLI's are Config's (a test checks that the command line without
# arguments builds exactly ``Config()``), and a setting's are config.SETTING_DEFAULTS; these
# tables only say them in --help.
DEFAULT_BUDGET, DEFAULT_EVAL_EVERY, DEFAULT_TARGET_EVERY = map(F.setting_defaults, ("budget", "eval_every",
                                                                                   "target_every"))
# what --set takes: every Config field without an option of its own (cli_flags.FIELD_FLAGS), so a
# field added to a concern is reachable at once; learning_starts, which follows --replay-capacity
# unless set, is one; the layouts follow --setting
SET_FIELDS = frozenset(FIELDS) - set(F.FLAGS) - {"layout"}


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


def parser() -> argparse.ArgumentParser:
    """The command line of experiments/run.py: one option per row of cli_flags.FIELD_FLAGS and per
    Values field, in cli_flags.GROUPS, and the options below that set no field."""
    ap = _Parser(
        prog="experiments/run.py", formatter_class=_Help,
        description="Train CEIL or a baseline in the Mining world: from scratch, or adapting a pre-trained "
                    "policy (docs/usage.md; the experiments: docs/design.md, section 7).")
    ap.add_argument("--quiet", action="store_true", help="no stage lines and no live progress line")
    groups = {key: ap.add_argument_group(title) for key, title in F.GROUPS.items()}
    groups["run"].add_argument("--setting", choices=SETTINGS, default="scratch",
                               help="learn from scratch, or adapt an --init policy to shifted layouts (env_adapt) "
                                    "or to a new main task (task_adapt)")
    F.add_field_options(groups)
    _run_options(groups["run"])
    _start_options(groups["start"])
    _process_options(groups["machine"])
    F.add_value_options(groups["values"])
    groups["values"].add_argument(
        "--sweep", default=None, metavar="NAME=V1,V2,...",
        help="one lane per value of a sweepable value NAME (times --seeds) in the same compiled program; seed s of "
             "every value starts from the same key; metrics.csv gains a 'sweep' column (default: none)")
    groups["other"].add_argument(
        "--set", nargs="+", default=None, metavar="FIELD=VALUE",
        help="any Config field (docs/usage.md), applied after the options above, e.g. --set exec_cap=40 "
             "known=\"('get_wood','make_stick')\" (default: none)")
    return ap


def _run_options(g):
    """The run's checkpoints and keys."""
    g.add_argument("--checkpoint-every", type=int, default=None,
                   help="requests per seed between resumable checkpoints (default: 5 x --eval-every)")
    g.add_argument("--key", type=int, default=0, help="PRNG seed of the whole run")
    g.add_argument("--first-seed", type=int, default=0,
                   help="the index of this run's first seed in --key's stream: seeds N .. N + --seeds - 1, so that "
                        "the seeds of one experiment can run as separate run folders (metrics.csv numbers them so; "
                        "the evaluation layouts are --key's whatever N)")


def _start_options(g):
    """What an adaptation starts from; the run folder, and what continues one."""
    g.add_argument("--init", default=None,
                   help="what an adaptation starts from: a policy file (.npz, e.g. policies/*.npz) or a bake_pork run "
                        "folder (then its snapshot is chosen by --init-success and --init-lane) (default: none; the "
                        "adaptation settings need one)")
    g.add_argument("--init-success", type=float, default=None,
                   help="with a run folder: start from the snapshot whose unseen success is closest to this "
                        "(default: none; a run folder needs it)")
    g.add_argument("--init-lane", type=int, default=None,
                   help="with a run folder of several seeds: the seed (lane) whose snapshot to start from "
                        "(default: the run's only lane)")
    g.add_argument("--init-unchecked", action="store_true",
                   help="start from the --init policy even if its algorithm or teacher differ from this run's or its "
                        "success is 0 (refused otherwise: docs/design.md, section 7b)")
    g.add_argument("--init-reset", default="", metavar="PARTS",
                   help=f"comma-separated, of {', '.join(INIT_RESETS)}: start these afresh (rho at 0, as a fresh "
                        "learner's) instead of carrying them over from the --init policy (default: none; the "
                        "parameters and known set are always carried)")
    g.add_argument("--out", default=None, help="run folder (default: runs/<setting>-<algo>-<teacher>)")
    g.add_argument("--resume", action="store_true", help="continue the interrupted run in --out, given its arguments")
    g.add_argument("--extend", default=None, metavar="RUN_FOLDER",
                   help="continue a finished scratch run folder to a larger --budget in a new --out, with its "
                        "arguments otherwise (its metrics, snapshots and final state are carried over; the folder "
                        "itself is left as it is) (default: none)")


def _process_options(g):
    """The CPU devices and processes a run starts with (experiments/run.py applies them before JAX)."""
    g.add_argument("--host-devices", type=int, default=None,
                   help="CPU devices JAX starts with (default: JAX's one; applied by experiments/run.py before JAX "
                        "starts, or set CEIL_JAX_HOST_DEVICES)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="several processes (hosts) training one run: the address of process 0's coordinator; with "
                        "--num-processes and --process-id, applied by experiments/run.py before JAX starts "
                        "(docs/performance.md, 'Lanes over devices': several processes) (default: none, one process)")
    g.add_argument("--num-processes", type=int, default=None,
                   help="processes of the run, with --coordinator (default: none, one process)")
    g.add_argument("--process-id", type=int, default=None,
                   help="this process's index, 0-N-1, with --coordinator (default: none, one process)")


def build(args) -> tuple[Config, Values, dict]:
    """Config, Values and run settings from parsed arguments; RunError on bad combinations."""
    setting = args.setting
    init_reset = _check_start(args)
    # an option left out takes its setting's default, then Config's (config.setting_config); a
    # value given is checked by its field's own rule (Config)
    try:
        config = setting_config(setting, **_fields(args))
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
    _check_processes(args)
    if not -2 ** 63 <= args.key < 2 ** 63:
        raise RunError(f"--key must be a 64-bit integer, got {args.key}")
    if not 0 <= args.first_seed <= 2 ** 31 - config.seeds:
        raise RunError(f"--first-seed must be an integer in 0-{2 ** 31 - config.seeds:,} (with --seeds "
                       f"{config.seeds}), got {args.first_seed}")
    ckpt_every = 5 * config.eval_every if args.checkpoint_every is None else args.checkpoint_every
    if ckpt_every <= 0:
        raise RunError(f"--checkpoint-every must be a positive integer, got {ckpt_every}")
    out = os.path.join("runs", f"{setting}-{args.algo}-{config.teacher}") if args.out is None else args.out
    return config, values, {"setting": setting, "out": out, "checkpoint_every": ckpt_every, "key": args.key,
                            "first_seed": args.first_seed, "extend": args.extend,
                            "init": args.init, "init_success": args.init_success, "init_lane": args.init_lane,
                            "init_unchecked": args.init_unchecked, "init_reset": init_reset, "sweep": sweep}


def _check_start(args) -> tuple:
    """That the setting, --task, --init and --extend fit together; the --init-reset parts."""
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
    return init_reset


def _fields(args) -> dict:
    """The Config fields the options give (None: the setting's or the preset's), --set's on top."""
    fields = F.field_values(args) | {"learning_starts": min(DEFAULTS["learning_starts"], args.replay_capacity)}
    return fields | parse_pairs(args.set, SET_FIELDS, "--set")


def _check_processes(args):
    """That --host-devices, --devices and the several-process options fit this process."""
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
