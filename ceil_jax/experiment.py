"""The experiment runner behind ``experiments/run.py`` (docs/usage.md): settings, run folders, progress,
outputs, checkpoints with exact resume, and adaptation from a pre-trained checkpoint.

A run folder holds config.json, metrics.csv, summary.json, curves.png, levels.png and
checkpoints/ (full resumable states in ``checkpoints/state``, light per-evaluation policy
snapshots in ``checkpoints/evals``).
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time

import jax

from . import checkpoint as CK
from . import devices as DV
from . import plotting as PL
from . import progress as PG
from . import snapshots as SN
from . import driver as DR
from .cli import build, check_paths, parser, setting_values
from .run_folder import RunError, check_resume, extension, summary, write_config, write_metrics, _per_seed


class _Stopped(Exception):
    """Raised at the end of a chunk after a Ctrl-C: the run stops there (``progress.Interrupt``)."""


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
    """The run ``args`` asks for: checked, started (fresh, resumed, extended, or from a policy),
    trained with its outputs written.  ``where``: what it has reached, for an interrupt's line."""
    t_start = time.perf_counter()
    config, values, opts = build(args)
    quiet = args.quiet or not DV.writes()  # (several processes: process 0 speaks and writes)
    where["speaking"] = not quiet
    stage = PG.stage_log(t_start)
    log = (lambda message: None) if quiet else stage
    check_paths(args, opts)
    out = opts["out"]
    if opts["init"] is not None:  # the policy's network where the command line names none (resumed alike)
        config = _fit_policy_network(config, opts, args.resume)
    if args.resume:
        resume_note = check_resume(out, config, values, opts)
    elif os.path.exists(os.path.join(out, "config.json")) or (os.path.isdir(out) and os.listdir(out)):
        raise RunError(f"{out!r} already holds a run; pass --resume to continue it or choose another --out")
    DV.barrier("ceil_jax: --out checked")  # (several processes: each has checked --out before process 0 writes)
    # --extend's source and --init's policy are read before building (compiling) anything
    extend = extension(opts["extend"], config, values, opts) if opts["extend"] is not None and not args.resume \
        else None
    init_path, init_info = _init_policy(config, opts) if opts["init"] is not None and not args.resume \
        else (None, None)
    log(f"{config.algo}, {config.teacher} teacher, {config.task}, {config.seeds} seed(s) x {config.budget:,} requests: "
        "building the protocol (the expert's T* table: computed once, then cached on disk) and the trainer")
    key = jax.random.PRNGKey(opts["key"])
    lanes, keys = DR.lane_grid(key, setting_values(values, opts["sweep"]), config.seeds, opts["first_seed"])
    run = DR.Run(config, key, lanes, keys=keys, log=log)
    if args.resume:
        _resume(run, out, log, resume_note, where)
    elif extend:
        _extend(run, opts["extend"], extend, log)
    elif init_path:
        try:
            run.learner = SN.load(run.learner, init_path, run.trainer.place, reset=opts["init_reset"])
        except SN.SnapshotError as e:
            raise RunError(str(e)) from None
    if not args.resume and DV.writes():
        write_config(out, config, values, opts, init_info, extend)
    where.update(run=run, out=out)  # from here an interrupt leaves something in --out
    ckdir = os.path.join(out, "checkpoints", "state")
    if extend:  # the source's policy snapshots, and a checkpoint to --resume from at once
        log("--extend: carrying its metrics and policy snapshots over and writing the first checkpoint")
        if DV.writes():
            shutil.copytree(os.path.join(opts["extend"], SN.FOLDER), os.path.join(out, SN.FOLDER))
            write_metrics(out, run.rows, opts["sweep"], config.seeds, opts["first_seed"])
        _save(run, ckdir, where)
    return _train(run, lanes, opts, quiet, log, where, t_start)


def _fit_policy_network(config, opts: dict, resume: bool):
    """``config`` with the network of the policy an adaptation run starts from where the command
    line gave none (``snapshots.fit_network``): the policy's as found, or on --resume the one the
    run folder's config.json records (``init_policy``)."""
    if resume:
        try:
            info = json.load(open(os.path.join(opts["out"], "config.json"))).get("init_policy")
        except (OSError, ValueError):
            info = None  # (check_resume says what is wrong with the folder)
        return SN.fit_network(config, info) if info else config
    try:
        return SN.fit_network(config, SN.start_info(opts["init"], opts["init_success"], opts["init_lane"]))
    except SN.SnapshotError as e:
        raise RunError(str(e)) from None


def _init_policy(config, opts: dict):
    """(file, what it is) of the policy an adaptation run starts from (``snapshots.choose``)."""
    try:
        return SN.choose(opts["init"], config, opts["init_success"], opts["init_lane"], opts["init_unchecked"])
    except SN.SnapshotError as e:
        raise RunError(str(e)) from None


def _save(run, ckdir: str, where: dict):
    """A checkpoint of the run as it is (``where["saved"]``: its requests, for an interrupt's line),
    unless its step is there already (a run resumed after its last checkpoint, stopped before its
    outputs were written: orbax refuses a second save of one step)."""
    if int(DV.host(run.learner.proto.requests).sum()) not in CK.steps(ckdir):
        CK.save(ckdir, run)
    where["saved"] = _per_seed(run.requests())


def _resume(run, out: str, log, note: str | None, where: dict):
    """``run`` continued from the last checkpoint of the run folder ``out``."""
    ckdir = os.path.join(out, "checkpoints", "state")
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
        if note:
            print(note, file=sys.stderr)


def _extend(run, src: str, extend: dict, log):
    """``run`` continued from the final checkpoint of the finished run folder ``src`` (budget
    ``extend["budget"]``), reopened to its own larger budget."""
    log(f"--extend: restoring the final checkpoint of {src} ({extend['budget']:,} requests per seed)")
    try:
        CK.restore(os.path.join(src, "checkpoints", "state"), run, other_budget=True)
    except (ValueError, FileNotFoundError) as e:
        raise RunError(f"--extend: {e}") from None
    if run.requests().tolist() != [extend["budget"]] * run.lanes:
        raise RunError(f"--extend: the last checkpoint of {src!r} is at requests "
                       f"{run.requests().tolist()}, not at its budget {extend['budget']:,}")
    run.reopen()


def _train(run, lanes: list, opts: dict, quiet: bool, log, where: dict, t_start: float) -> int:
    """The training loop of a started run: a policy snapshot and metrics.csv at every evaluation,
    a checkpoint every checkpoint_every requests of the slowest seed, Ctrl-C held to the end of
    the chunk in flight (then a checkpoint, one line, exit 130); then its outputs.  ``lanes``:
    the Values of every lane."""
    config, out, sweep = run.config, opts["out"], opts["sweep"]
    ckdir = os.path.join(out, "checkpoints", "state")
    t0 = time.perf_counter()
    before = {k: run.counters.get(k, 0.0) for k in ("compile_s", "wall_s", "eval_s")}
    every = opts["checkpoint_every"]
    # time spent writing outputs, and the next checkpoint (requests of the slowest seed)
    io = {"s": 0.0, "next_ckpt": (int(run.requests().min()) // every + 1) * every, "saved": False}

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
        io["saved"] = slowest >= io["next_ckpt"] and not run.finished()
        if io["saved"]:
            t_io = time.perf_counter()
            _save(run, ckdir, where)
            io["next_ckpt"] = (slowest // every + 1) * every
            io["s"] += time.perf_counter() - t_io
        if interrupt.asked and not run.finished():
            raise _Stopped  # at a chunk's end: the state is that of a completed chunk

    def progress(p):
        if not quiet:
            print(PG.line(p), end="", file=sys.stderr, flush=True)

    with interrupt:
        try:
            run.run(progress=progress, on_rows=on_rows, after_chunk=after_chunk)
        except _Stopped:
            if not quiet:
                print(file=sys.stderr)
            if not io["saved"]:  # (the chunk the interrupt came in may have written its checkpoint already)
                _save(run, ckdir, where)
            print(interrupted_line(where), file=sys.stderr)
            return 130
    if not quiet:
        print(file=sys.stderr)
    log("writing the last checkpoint, metrics, summary and figures")
    t_io = time.perf_counter()
    _save(run, ckdir, where)
    summ = summary(run, run.counters["compile_s"], sweep)
    if not DV.writes():
        return 0
    write_metrics(out, run.rows, sweep, config.seeds, opts["first_seed"])
    PL.run_figures(out, f"{opts['setting']}: {config.algo}, {config.teacher} teacher, {config.task}")
    # this process's wall time, split so that the parts add up to it
    split = {"setup_s": t0 - t_start} | {k: run.counters.get(k, 0.0) - before[k] for k in before} | \
        {"outputs_s": io["s"] + time.perf_counter() - t_io}
    split["train_s"] = split.pop("wall_s")
    split["total_s"] = time.perf_counter() - t_start
    split["other_s"] = split["total_s"] - sum(v for k, v in split.items() if k != "total_s")
    summ["time_this_process"] = split
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summ, f, indent=2)
    fs = summ["final_success"]
    print(f"done: final success {fs['mean']:.3f} +/- {fs['std']:.3f} over {run.lanes} "
          f"{'lanes' if sweep else 'seeds'}; outputs in {out}")
    note = PG.no_difference_note(run.rows, lanes, config.seeds, f"the {run.lanes // config.seeds} values "
                                 f"of {sweep['name']}", "a larger --budget") if sweep else None
    if note:
        print(note, file=sys.stderr)
    return 0
