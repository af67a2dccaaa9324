"""Test-time evaluation (SPEC 4): the learner alone, silently executing the main task on fixed
unseen layouts from the ``eval`` key stream (disjoint from every training layout)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import tasks as T
from . import trees
from . import world as W
from .decisions import DEPTH, DO, PRIM0
from .protocol import Protocol, make


class Evaluation(NamedTuple):
    """One evaluation over ``n`` layouts."""
    rate: float  # share of layouts solved
    success: np.ndarray  # bool [n]
    steps: np.ndarray  # int32 [n], primitive steps taken
    root_decisions: int  # decisions made with only the main task on the stack
    root_primitives: int  # ... of which primitives (the learner walking flat, not pushing a subtask)
    main_estimate: float = float("nan")  # the classifier's mean estimate for the main task at the start states
    # per task [3, 19]: over the instances the greedy episodes pushed (and the main task at the
    # start), the sum of the classifier's estimates where each was pushed, the sum of their
    # hindsight labels (completed with no failed execution inside), and their count (SPEC 7c)
    calibration: np.ndarray = np.zeros((3, T.N_TASKS))
    # a reliability table over every such instance: [2, RELIABILITY_BINS] instances whose estimate
    # fell in each tenth of [0, 1], and how many of them were completed
    reliability: np.ndarray = np.zeros((2, 10))

    @property
    def root_primitive_share(self) -> float:
        return self.root_primitives / self.root_decisions if self.root_decisions else float("nan")


RELIABILITY_BINS = 10


def eval_keys(seed: int, n: int):
    """Keys of ``n`` fixed evaluation layouts from the eval stream (disjoint from training)."""
    return jax.random.split(W.stream(jax.random.PRNGKey(seed), "eval"), n)


def make_evaluator(proto: Protocol, policy, n_layouts: int, chunk: int = 64):
    """Test-time evaluation (SPEC 4): from fresh unseen layouts the learner executes the main
    task silently ([do] at the root, then its own decisions under the execution mask, no
    teacher) under the episode caps.  Returns ``evaluate(params, known, layout_keys, key) ->
    Evaluation`` (success rate, success bool [n], primitive steps int32 [n], and the decisions
    taken at the root and how many of them were primitives); deterministic given its keys.
    Pass a greedy policy (no exploration) for the paper's metric.  A policy returns (u, gate) or
    (u, gate, p) with p float [B] the execution classifier's estimate for the current intention;
    with p the evaluation also measures calibration (``Evaluation.main_estimate``,
    ``Evaluation.calibration``: each entry's estimate at the state where it was pushed, against
    its hindsight label when it was popped)."""
    cfg = proto.config
    if cfg.hindsight_judge == "outcome" and 0 < cfg.own_episodes < 1:
        # every evaluation episode is the learner's own greedy execution: all of them give hindsight
        # labels (training labels only its own episodes', chosen by the start layout's hash)
        proto = make(cfg.replace(own_episodes=1.0))
    main = cfg.task_id
    params_layout = cfg.layout_params
    prod = T.PRODUCT[main]
    values = cfg.values()  # costs only feed records, which evaluation discards

    def start(worlds):
        conv = jax.vmap(proto.new_conversation)(worlds)
        return conv.replace(executing=jnp.ones(n_layouts, bool), exec_depth=jnp.ones(n_layouts, jnp.int32))

    def one(c, u, known, key):
        """The same micro-step as training, inside the execution of the root; records and
        requests are dropped.  Returns (conversation, episode ended)."""
        a = proto.advance(c, u, jnp.array(False), key, known, jnp.zeros(T.N_TASKS), values)
        return a.conv, a.episode_end, a.emission.hindsight

    @jax.jit
    def run(params, conv, done, known, key, cal):
        def body(carry, k):
            c, done, roots, (est, fresh, sums, rel) = carry
            legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
            k_pol, k_step = jax.random.split(k)
            out = policy(params, k_pol, c, legal)
            u = out[0]
            p = out[2] if len(out) > 2 else jnp.full(n_layouts, jnp.nan)
            # the estimate of an entry just pushed (the main task: at the start), where it was pushed
            est = jnp.where(fresh[:, None] & (jnp.arange(DEPTH)[None, :] == (c.depth - 1)[:, None]), p[:, None], est)
            at_root = ~done & (c.depth == 1)
            prim = (u >= PRIM0) & (u < DO)
            roots = roots + jnp.stack([at_root.sum(), (at_root & prim).sum()]).astype(jnp.int32)
            c2, end, h = jax.vmap(one, in_axes=(0, 0, None, 0))(c, u, known, jax.random.split(k_step, n_layouts))
            seen = h.valid & ~done[:, None] & jnp.isfinite(est)  # (an entry cut where it was pushed has none)
            popped = (h.intention[..., None] == jnp.arange(T.N_TASKS)) & seen[..., None]
            sums = sums + jnp.stack([jnp.sum(jnp.where(popped, est[..., None], 0.0), (0, 1)),
                                     jnp.sum(jnp.where(popped, h.label[..., None], 0.0), (0, 1)),
                                     jnp.sum(popped, (0, 1)).astype(jnp.float32)])
            b = jnp.clip(jnp.floor(jnp.nan_to_num(est) * RELIABILITY_BINS), 0, RELIABILITY_BINS - 1).astype(jnp.int32)
            in_bin = (b[..., None] == jnp.arange(RELIABILITY_BINS)) & seen[..., None]  # [n, 8, bins]
            rel = rel + jnp.stack([jnp.sum(in_bin, (0, 1)).astype(jnp.float32),
                                   jnp.sum(jnp.where(in_bin, h.label[..., None], 0.0), (0, 1))])
            fresh = ~done & (c2.depth > c.depth)
            est = jnp.where(fresh[:, None] & (jnp.arange(DEPTH)[None, :] == (c2.depth - 1)[:, None]), jnp.nan, est)
            c = trees.where(done, c, c2)  # a finished evaluation episode stays as it ended
            return (c, done | end, roots, (est, fresh, sums, rel)), None

        (conv, done, roots, cal), _ = jax.lax.scan(body, (conv, done, jnp.zeros(2, jnp.int32), cal),
                                                   jax.random.split(key, chunk))
        return conv, done, roots, cal

    start_jit = jax.jit(start)

    def evaluate(params, known, layout_keys, key):
        conv = start_jit(W.resets(layout_keys, main, params_layout))  # the layouts: a program shared by all
        done = jnp.zeros(n_layouts, bool)
        roots = np.zeros(2, np.int64)
        cal = (jnp.full((n_layouts, DEPTH), jnp.nan), jnp.ones(n_layouts, bool), jnp.zeros((3, T.N_TASKS)),
               jnp.zeros((2, RELIABILITY_BINS)))
        for i in range(-(-proto.decision_cap // chunk)):
            conv, done, r, cal = run(params, conv, done, known, jax.random.fold_in(key, i), cal)
            roots += np.asarray(r)
            if bool(jnp.all(done)):
                break
        success = np.asarray(conv.world.inventory[:, prod] >= 1)
        est, _, sums, rel = cal
        return Evaluation(float(success.mean()), success, np.asarray(conv.world.steps), int(roots[0]), int(roots[1]),
                          float(np.mean(np.asarray(est[:, 0]))), np.asarray(sums, np.float64),
                          np.asarray(rel, np.float64))

    return evaluate
