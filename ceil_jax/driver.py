"""The Python driver of a training run: ``Run`` (the learner state plus the counters of the loop,
one chunk of acting then its updates per ``step``, evaluations on schedule), and the API's
``train`` and ``sweep``.  ``Run.run`` is the one driver loop, with callbacks for new metric rows
and for each chunk; the command line (``experiment``) and the research drivers use it.  A metric
row is built from the counters by ``metric_rows.metric_row``.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import devices as DV
from . import metric_rows as MR
from . import progress as PG
from . import replay as RB
from . import tasks as T
from . import world as W
from .config import MAX_LANES, Config, Values, as_written
from .learner import DIAG_NAMES, LOSS_NAMES
from .metric_rows import STAT_NAMES
from .training import Trainer, make_train, stack_values

def lane_keys(key, lanes, first=0):
    """One key per lane, seeds ``first`` .. ``first + lanes - 1`` of the training stream of ``key``
    (disjoint from the stream whose keys draw the evaluation layouts)."""
    train = W.stream(key, "train")
    return jax.vmap(lambda i: jax.random.fold_in(train, i))(first + jnp.arange(lanes, dtype=jnp.uint32))


def lane_grid(key, values: list[Values], seeds: int, first_seed: int = 0) -> tuple[list[Values], jax.Array]:
    """The lanes of a grid of ``values`` (one Values per setting) x ``seeds``: lane = setting
    index * seeds + seed, and seed s of every setting starts from the same key (common random
    numbers), seeds ``first_seed`` .. of ``key``'s training stream.  Returns (Values per lane
    [V * seeds], keys [V * seeds, 2])."""
    lanes = [v for v in values for _ in range(seeds)]
    return lanes, jnp.concatenate([lane_keys(key, seeds, first_seed)] * len(values))


class Run:
    """A training run: the learner state plus the Python-side counters of the driver loop.

    ``step()`` runs one chunk (acting, then its updates); ``run()`` loops until every lane has
    spent its budget, evaluating each lane at requests 0, eval_every, 2 * eval_every, ... and at
    the end of its budget.  Everything needed to continue exactly is in ``learner``, ``rows``
    and ``counters`` (what ``checkpoint.save`` writes).  ``counters``, JSON-able by design:
      chunks, updates: chunks run and updates made (the most any lane made in a chunk, summed);
      wall_s, compile_s, init_s, eval_s: seconds running chunks, compiling (the first chunk each
        process that drove the run ran: it compiles, so a resumed run's first chunk counts here,
        not in wall_s), building the learners, evaluating;
      next_eval [L]: requests at which each lane is next evaluated (None once it is finished);
      done [L]: whether each lane has spent its budget; update_credit [L]: each lane's fraction
        of an update carried to the next chunk (update_unit 'request');
      acc_stats / tot_stats [L, STAT_NAMES]: chunk statistics since the lane's last evaluation /
        since the start; acc_levels [L, 4]: talking decisions per utterance level; acc_execs
        [L, 2, tasks]: ended and satisfied executions per intention; acc_losses [L, LOSS_NAMES +
        DIAG_NAMES] and acc_updates [L]: summed loss terms and updates since the last evaluation."""

    def __init__(self, config: Config, key, values: Values | list[Values] | None = None, lanes: int | None = None,
                 trainer: Trainer | None = None, keys=None, log: Callable[[str], None] | None = None):
        self.config = config
        self.log = log or (lambda message: None)  # told what the run is doing (``experiments/run.py``)
        n = len(values) if isinstance(values, list) else lanes
        if n is not None and n > MAX_LANES:
            raise ValueError(f"{n:,} lanes asked for; at most {MAX_LANES:,} (the lanes of one compiled program)")
        if values is None:
            values = [config.values()] * (lanes or config.seeds)
        if isinstance(values, Values) and jnp.ndim(values.lr) == 0:
            values = [values] * (lanes or config.seeds)
        self.values = stack_values(values) if isinstance(values, list) else values
        self.lanes = int(self.values.lr.shape[0])
        self.trainer = trainer or make_train(config, self.lanes)
        self.updates_per_chunk = max(1, int(round(config.replay_ratio * config.n_worlds * config.chunk
                                                  / config.batch_size)))
        lane_keys = self.lane_keys(key, self.lanes) if keys is None else keys
        t0 = time.perf_counter()
        self.learner = self.trainer.init(lane_keys)
        jax.block_until_ready(self.learner)
        self.counters = {
            "chunks": 0, "updates": 0, "wall_s": 0.0, "compile_s": 0.0, "init_s": time.perf_counter() - t0, "eval_s": 0.0,
            "next_eval": [0] * self.lanes, "done": [False] * self.lanes,
            "acc_stats": np.zeros((self.lanes, len(STAT_NAMES))), "acc_levels": np.zeros((self.lanes, 4)),
            "acc_execs": np.zeros((self.lanes, 2, T.N_TASKS)),
            "acc_losses": np.zeros((self.lanes, len(LOSS_NAMES) + len(DIAG_NAMES))), "acc_updates": np.zeros(self.lanes),
            "tot_stats": np.zeros((self.lanes, len(STAT_NAMES))), "update_credit": [0.0] * self.lanes,
            "acc_recycled": np.zeros(self.lanes),
        }
        self.rows: list[dict] = []
        self._stepped = False  # whether this process has run a chunk of this run (the first compiles)

    lane_keys = staticmethod(lane_keys)  # the module function, for Run.lane_keys(key, lanes)

    # -- the loop ---------------------------------------------------------------------------------
    def requests(self) -> np.ndarray:
        return DV.host(self.learner.proto.requests)

    def active(self) -> np.ndarray:
        return ~np.asarray(self.counters["done"])

    def finished(self) -> bool:
        return all(self.counters["done"])

    def reopen(self):
        """After a finished run was restored into this one, built with a larger budget: every
        lane below the budget is active again and is next evaluated at the next multiple of
        eval_every past its requests (``experiments/run.py --extend``)."""
        req, every = self.requests(), self.config.eval_every
        for lane in range(self.lanes):
            if req[lane] < self.config.budget:
                self.counters["done"][lane] = False
                self.counters["next_eval"][lane] = (int(req[lane]) // every + 1) * every

    def frl_eps(self) -> jax.Array:
        c = self.config
        frac = np.clip(self.requests() / (c.frl_eps_fraction * c.budget), 0.0, 1.0)
        return jnp.asarray(c.frl_eps_start + frac * (c.frl_eps_end - c.frl_eps_start), jnp.float32)

    def updates_due(self, stats) -> np.ndarray:
        """Updates of each lane (int [L]) after a chunk whose statistics are ``stats``
        [L, STAT_NAMES]: replay_ratio gradient samples per micro-step (``updates_per_chunk``), or
        per request the lane made in the chunk, its fraction carried to the next chunk; 0 for a
        lane past its budget.  A lane with fewer updates due than another is masked out of the
        extra ones (its parameters and optimizer stay), so each lane gets its own schedule."""
        c, active = self.config, self.active()
        if c.update_unit == "micro_step":
            return np.where(active, self.updates_per_chunk, 0)
        credit = np.asarray(self.counters["update_credit"], np.float64)
        credit = credit + c.replay_ratio * stats[:, STAT_NAMES.index("requests")] / c.batch_size
        n = np.where(active, np.floor(credit), 0).astype(int)
        self.counters["update_credit"] = (credit - n).tolist()
        return n

    def beta(self) -> np.ndarray:
        """The follow-the-teacher probability of each lane now (SPEC 6b schedule)."""
        return self.config.beta_at(self.requests())

    def step(self):
        """One chunk: the evaluations that are due, acting, then this chunk's updates."""
        self._evaluate_due()
        if self.finished():
            return
        t0 = time.perf_counter()
        first = not self._stepped
        if first:
            self.log("compiling the acting chunk and the update (the first chunk)")
        stats = self._act()
        if self.learning_started():
            self._learn(self.updates_due(stats))
        jax.block_until_ready(self.learner.params)
        self.counters["compile_s" if first else "wall_s"] += time.perf_counter() - t0
        self._stepped = True
        self.counters["chunks"] += 1
        for lane, spent in enumerate(self.requests() >= self.config.budget):
            if spent:
                self.counters["done"][lane] = True
        self._evaluate_due(final=True)

    # -- the work of a chunk ----------------------------------------------------------------------
    def _act(self) -> np.ndarray:
        """One chunk of acting in every active lane; adds its statistics to the counters and
        returns them (float [L, STAT_NAMES])."""
        self.learner, (stats, levels, execs) = self.trainer.act(
            self.learner, self.values, self.frl_eps()[:, None], jnp.asarray(self.beta()), jnp.asarray(self.active()),
            jnp.full(self.lanes, self.config.budget, jnp.int32))
        stats = DV.host(stats)
        self.counters["acc_stats"] += stats
        self.counters["tot_stats"] += stats
        self.counters["acc_levels"] += DV.host(levels)
        self.counters["acc_execs"] += DV.host(execs)
        return stats

    def learning_started(self) -> bool:
        """Every lane's replay holds at least ``learning_starts`` records (and one at least)."""
        return int(np.min(DV.host(RB.total(self.learner.replay)))) >= max(self.config.learning_starts, 1)

    def _learn(self, due: np.ndarray):
        """``due`` [L] updates per lane (the lanes with fewer due are masked out of the later
        ones), each lane's target synced after every ``target_every``-th of its updates (and its
        dormant units recycled after every ``redo_every``-th, when that is not 0).  The
        schedule is computed on the host from the update counts at the chunk's start, so nothing
        waits for the device between updates; the loss terms come back once, after the chunk."""
        tr, every = self.trainer, self.config.target_every
        before = DV.host(self.learner.updates)
        terms, masks, recycled = [], [], []
        redo_every, threshold = self.config.redo_every, jnp.full(self.lanes, self.config.redo_threshold, jnp.float32)
        for i in range(int(due.max(initial=0))):
            mask = due > i  # lanes that still have an update due in this chunk
            self.learner, lterms = tr.update(self.learner, self.values, jnp.asarray(mask))
            terms.append(lterms)
            masks.append(mask)
            sync = mask & ((before + i + 1) % every == 0)  # a masked lane has made updates 0..i of this chunk
            if sync.any():
                self.learner = tr.sync_target(self.learner, jnp.asarray(sync))
            if redo_every and (redo := mask & ((before + i + 1) % redo_every == 0)).any():
                # ReDo (recycle.py): the dormant units of the lanes at a multiple of redo_every recycled
                self.learner, counts = tr.recycle(self.learner, threshold, jnp.asarray(redo))
                recycled.append(counts)
        self.counters["updates"] += len(terms)
        for lterms, mask in zip(terms, masks):
            self.counters["acc_losses"] += DV.host(lterms) * mask[:, None]
            self.counters["acc_updates"] += mask
        for counts in recycled:
            self.counters["acc_recycled"] += DV.host(counts).sum(1)

    def _evaluate_due(self, final=False):
        t0 = time.perf_counter()
        try:
            self._evaluate_due_lanes(final)
        finally:
            self.counters["eval_s"] = self.counters.get("eval_s", 0.0) + time.perf_counter() - t0

    def _evaluate_due_lanes(self, final):
        c = self.config
        req = self.requests()
        due = []
        for lane in range(self.lanes):
            at_end = self.counters["done"][lane] and self.counters["next_eval"][lane] is not None
            if (self.counters["next_eval"][lane] is not None and req[lane] >= self.counters["next_eval"][lane]) or \
                    (final and at_end):
                due.append(lane)
        if not due:
            return
        if not self.rows:
            self.log(f"evaluating on {self.config.eval_layouts} unseen layouts and {self.config.heldout_states} "
                     "held-out states (the first time compiles the evaluator and builds the held-out set)")
        host = {name: DV.host(x) for name, x in (("updates", self.learner.updates), ("rho", self.learner.proto.rho),
                                                  ("steps", self.learner.proto.conv.world.steps))}
        for lane, measured in zip(due, self._evaluations(due)):
            self._record(lane, measured, req, host)
            if self.counters["done"][lane]:
                self.counters["next_eval"][lane] = None
            else:
                self.counters["next_eval"][lane] = (int(req[lane]) // c.eval_every + 1) * c.eval_every

    def _evaluations(self, lanes: list[int]) -> np.ndarray:
        """[len(lanes), 5 + 3 * 19]: unseen success, root primitive share, held-out navigation and
        other accuracy, the main task's mean estimate at the start states, and the calibration
        sums per task (evaluation.Evaluation.calibration) of each lane, each computed by the
        process that holds the lane and shared."""
        out = np.full((len(lanes), 5 + 3 * T.N_TASKS), np.nan)
        for i, lane in enumerate(lanes):
            ev = self.trainer.evaluate(self.learner, self.values, lane)
            if ev is not None:
                out[i] = (ev.rate, ev.root_primitive_share, *self.trainer.heldout(self.learner, lane), ev.main_estimate,
                          *np.asarray(ev.calibration).reshape(-1))
        return DV.share(out, [self.trainer.layout.lane_process(lane) for lane in lanes])

    def _record(self, lane, measured, req, host):
        """Appends ``lane``'s metric row (``metric_rows.metric_row``) to ``rows``; the lane's
        counters since its previous point start again from 0."""
        self.rows.append(MR.metric_row(lane, measured, req, host, self.counters, self.beta()[lane]))
        for name in ("acc_stats", "acc_levels", "acc_execs", "acc_losses", "acc_updates", "acc_recycled"):
            self.counters[name][lane] = 0

    def run(self, progress: Callable[[dict], None] | None = None, stop_after_chunks: int | None = None,
            on_rows: Callable[[list[dict]], None] | None = None, after_chunk: Callable[["Run"], None] | None = None):
        """The driver loop: chunks until every lane spent its budget (or ``stop_after_chunks``
        chunks).  After each chunk, in this order: ``on_rows(rows)`` with the metric rows its
        evaluations added (if any; e.g. write them, save snapshots), ``after_chunk(run)`` (e.g. a
        checkpoint), ``progress(run.progress())``.  The CLI (``experiment``) and the research
        drivers use this one loop."""
        n = 0
        while not self.finished():
            seen = len(self.rows)
            self.step()
            n += 1
            if on_rows is not None and len(self.rows) != seen:
                on_rows(self.rows[seen:])
            if after_chunk is not None:
                after_chunk(self)
            if progress is not None:
                progress(self.progress())
            if stop_after_chunks is not None and n >= stop_after_chunks:
                break
        return self

    def progress(self) -> dict:
        req = self.requests()
        wall = max(self.counters["wall_s"], 1e-9)
        done_req = float(np.minimum(req, self.config.budget).sum())
        rate = (float(self.counters["tot_stats"][:, STAT_NAMES.index("requests")].sum()) / wall) if self.counters["chunks"] > 1 else float("nan")
        left = self.lanes * self.config.budget - done_req
        latest = {}
        for r in self.rows:
            latest[r["lane"]] = r["eval_success"]
        return {"requests": req.tolist(), "budget": self.config.budget, "requests_per_s": rate,
                "eta_s": left / rate if rate == rate and rate > 0 else float("nan"),
                "eval_success": [latest.get(l) for l in range(self.lanes)], "chunks": self.counters["chunks"],
                "updates": self.counters["updates"]}

    def curves(self, metric: str = "eval_success") -> tuple[np.ndarray, np.ndarray]:
        """(requests [L, P], metric [L, P]) at each lane's evaluation points (NaN-padded)."""
        per = [[r for r in self.rows if r["lane"] == l] for l in range(self.lanes)]
        p = max(len(x) for x in per)
        req = np.full((self.lanes, p), np.nan)
        val = np.full((self.lanes, p), np.nan)
        for l, rows in enumerate(per):
            for i, r in enumerate(rows):
                req[l, i], val[l, i] = r["requests"], r[metric]
        return req, val


@dataclasses.dataclass
class TrainResult:
    """What ``train`` and ``sweep`` return: curves as arrays and a tidy table of rows."""

    config: Config
    requests: np.ndarray  # [..., P] requests at each evaluation point
    eval_success: np.ndarray  # [..., P]
    table: list[dict]
    run: Run
    costs: list | None = None

    @property
    def final_success(self) -> np.ndarray:
        """Success at each learner's last evaluation, shape eval_success.shape[:-1]."""
        flat = self.eval_success.reshape(-1, self.eval_success.shape[-1])
        last = np.array([row[~np.isnan(row)][-1] for row in flat])
        return last.reshape(self.eval_success.shape[:-1])


def _printer(progress, config: Config, lanes: int):
    """(progress callback, stage log, end) of ``train`` and ``sweep``: ``progress`` True prints
    what the run is doing and its live progress line on stderr, as experiments/run.py does; a
    callable gets ``Run.progress()`` after each chunk; None or False: nothing."""
    if progress is not True:
        return (None if progress is False else progress), None, lambda: None
    log = PG.stage_log(time.perf_counter())
    log(f"{config.algo}, {config.teacher} teacher, {config.task}, {lanes} lane(s) x {config.budget:,} requests: "
        "building the protocol and the trainer (progress=False: silent)")
    return (lambda p: print(PG.line(p), end="", file=sys.stderr, flush=True)), log, \
        (lambda: print(file=sys.stderr, flush=True))


def train(config: Config, key, values: Values | None = None, progress=True) -> TrainResult:
    """Train ``config.seeds`` independent learners (one compiled program) until each has spent
    ``config.budget`` requests.  Curves have shape [seeds, points].  ``progress``: True prints
    what the run is doing and a live progress line on stderr; False or None nothing; a callable
    gets ``Run.progress()`` (a dict) after each chunk."""
    show, log, end = _printer(progress, config, config.seeds)
    run = Run(config, key, values, log=log).run(show)
    end()
    req, succ = run.curves()
    return TrainResult(config=config, requests=req, eval_success=succ, table=run.rows, run=run)


def sweep(config: Config, costs, seeds: int | None = None, key=None, values: Values | None = None,
          progress=True) -> TrainResult:
    """Sweep cost coefficients x seeds in one compiled program (lanes = costs x seeds).

    ``costs``: a list of (cost_correct, cost_wrong, cost_evaluate) triples or dicts of Values
    fields.  Seed s of every cost setting starts from the same key (common random numbers).
    Curves have shape [len(costs), seeds, points]; ``table`` rows carry cost and seed columns.
    ``progress`` as ``train``'s; printing, it ends with a note where the cost settings have made
    no difference yet (``progress.same_so_far``)."""
    seeds = seeds or config.seeds
    key = jax.random.PRNGKey(0) if key is None else key
    if not costs:
        raise ValueError("costs must list at least one setting")
    if len(costs) * seeds > MAX_LANES:
        raise ValueError(f"{len(costs)} cost settings x {seeds} seeds is {len(costs) * seeds:,} lanes; at most "
                         f"{MAX_LANES:,} are allowed (the lanes of one compiled program)")
    base = values or config.values()
    settings = [Values.make(**(base.as_dict() | (dict(c) if isinstance(c, dict) else
                                                 dict(zip(("cost_correct", "cost_wrong", "cost_evaluate"), c)))))
                for c in costs]
    n = len(costs)
    show, log, end = _printer(progress, config, n * seeds)
    lane_values, keys = lane_grid(key, settings, seeds)  # lane = cost_index * seeds + seed
    run = Run(config, key, lane_values, keys=keys, log=log).run(show)
    end()
    note = PG.no_difference_note(run.rows, lane_values, seeds, f"the {n} cost settings", "a larger budget")
    if progress is True and note:
        print(note, file=sys.stderr)
    req, succ = run.curves()
    for r in run.rows:
        ci, s = divmod(r["lane"], seeds)
        r["cost_index"], r["seed"] = ci, s
        r["cost_correct"], r["cost_wrong"], r["cost_evaluate"] = (as_written(getattr(lane_values[r["lane"]], f))
                                                                  for f in ("cost_correct", "cost_wrong", "cost_evaluate"))
    return TrainResult(config=config, requests=req.reshape(n, seeds, -1), eval_success=succ.reshape(n, seeds, -1),
                       table=run.rows, run=run, costs=list(costs))
