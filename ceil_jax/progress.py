"""What a run says while it runs, shared by the command line (``experiment``) and the API's
``driver.train`` / ``driver.sweep``: the live progress line, the stage lines, Ctrl-C deferred to
the end of the chunk in flight, and whether the settings of a sweep have made any difference yet.
"""
from __future__ import annotations

import dataclasses
import math
import signal
import sys
import threading
import time

import numpy as np


def line(p: dict) -> str:
    """The live progress line of a run (``driver.Run.progress()``; printed on stderr over itself,
    a carriage return first): the requests each seed has made, one count where they agree, else
    the slowest and fastest seed's; the budget per seed; requests/s over all seeds; each seed's
    latest unseen success; the ETA."""
    req = p["requests"]
    made = f"{min(req):,}" if min(req) == max(req) else f"{min(req):,}-{max(req):,} (slowest-fastest seed)"
    ev = " ".join("-" if e is None else f"{e:.2f}" for e in p["eval_success"])
    rate, eta = p["requests_per_s"], p["eta_s"]
    eta_s = "?" if eta != eta else time.strftime("%H:%M:%S", time.gmtime(eta))
    return (f"\rrequests {made} / {p['budget']:,}{' per seed' if len(req) > 1 else ''}  "
            f"{'?' if rate != rate else f'{rate:,.0f}'} req/s  eval success [{ev}]  ETA {eta_s}  ")


def stage_log(t0: float):
    """A function printing one stage line on stderr, ``[  12.3 s] message``, timed from ``t0``."""
    def log(message: str):
        print(f"\r[{time.perf_counter() - t0:7.1f} s] {message}", file=sys.stderr, flush=True)
    return log


class Interrupt:
    """Ctrl-C deferred to the end of the chunk in flight, while inside ``with``: a SIGINT sets
    ``asked`` (the caller stops at its next chunk boundary, so the state it checkpoints is that of
    a completed chunk); a second one raises KeyboardInterrupt at once.  Only in the main thread of
    a process that runs alone, where SIGINT has Python's default handler: elsewhere (several
    processes, which would have to agree on the chunk) SIGINT is left as it is."""

    def __init__(self, processes: int = 1):
        self.asked = False
        self._on = processes == 1
        self._previous = None

    def _stop(self, signum, frame):
        if self.asked:
            raise KeyboardInterrupt
        self.asked = True

    def __enter__(self):
        if self._on and threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._stop)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        return False


def _alike(a, b) -> bool:
    if isinstance(a, (float, np.floating)) or isinstance(b, (float, np.floating)):
        return (a != a and b != b) or math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-7)
    return a == b


def same_so_far(rows: list[dict], seeds: int) -> bool:
    """Whether the settings of a sweep (lane = setting * seeds + seed) have made no difference yet:
    seed s's metric rows alike under every setting in every column but wall_s (numbers equal to
    float32 rounding, which each lane's own arithmetic may differ by; NaN alike)."""
    per: dict = {}
    for r in rows:
        per.setdefault(r["lane"], []).append(r)
    return all(len(rs) == len(per.get(lane % seeds, ())) and all(
        a.keys() == b.keys() and all(_alike(a[k], b[k]) for k in a if k not in ("lane", "wall_s"))
        for a, b in zip(rs, per[lane % seeds])) for lane, rs in per.items())


def sweep_reason(rows: list[dict], lane_values: list) -> str:
    """Why settings (the ``Values`` of each lane) that differ in cost_evaluate alone have made no
    difference yet (": ..."), or "": it enters only through the [do] decisions (their reward, and
    the evaluative request that ends each execution), and no learner has ended an execution."""
    differ = {f.name for f in dataclasses.fields(lane_values[0])
              if len({float(getattr(v, f.name)) for v in lane_values}) > 1}
    if differ == {"cost_evaluate"} and not any(r["evaluative_requests"] for r in rows):
        return (": cost_evaluate enters only through the [do] decisions (their reward, and the evaluative request "
                "ending each execution), and no learner has ended an execution yet (evaluative_requests 0)")
    return ""


def no_difference_note(rows: list[dict], lane_values: list, seeds: int, what: str, longer: str) -> str | None:
    """The note that ends a sweep whose settings (``what``, e.g. "the 2 cost settings") have made
    no difference yet (``same_so_far``), with its reason where known; None where they have, or
    where there is one setting."""
    if len(lane_values) <= seeds or not same_so_far(rows, seeds):
        return None
    return (f"note: {what} have made no difference yet: every seed's metrics are the same under each"
            f"{sweep_reason(rows, lane_values)}; {longer} is needed to tell them apart")
