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
from .config import Values
from .decisions import DO, PRIM0
from .protocol import Protocol


class Evaluation(NamedTuple):
    """One evaluation over ``n`` layouts."""
    rate: float  # share of layouts solved
    success: np.ndarray  # bool [n]
    steps: np.ndarray  # int32 [n], primitive steps taken
    root_decisions: int  # decisions made with only the main task on the stack
    root_primitives: int  # ... of which primitives (the learner walking flat, not pushing a subtask)

    @property
    def root_primitive_share(self) -> float:
        return self.root_primitives / self.root_decisions if self.root_decisions else float("nan")


def eval_keys(seed: int, n: int):
    """Keys of ``n`` fixed evaluation layouts from the eval stream (disjoint from training)."""
    return jax.random.split(W.stream(jax.random.PRNGKey(seed), "eval"), n)


def make_evaluator(proto: Protocol, policy, n_layouts: int, chunk: int = 64):
    """Test-time evaluation (SPEC 4): from fresh unseen layouts the learner executes the main
    task silently ([do] at the root, then its own decisions under the execution mask, no
    teacher) under the episode caps.  Returns ``evaluate(params, known, layout_keys, key) ->
    Evaluation`` (success rate, success bool [n], primitive steps int32 [n], and the decisions
    taken at the root and how many of them were primitives); deterministic given its keys.
    Pass a greedy policy (no exploration) for the paper's metric."""
    cfg = proto.config
    main = cfg.task_id
    params_layout = cfg.layout_params
    prod = T.PRODUCT[main]
    values = Values.make()  # costs only feed records, which evaluation discards

    def start(worlds):
        conv = jax.vmap(proto.new_conversation)(worlds)
        return conv.replace(executing=jnp.ones(n_layouts, bool), exec_depth=jnp.ones(n_layouts, jnp.int32))

    def one(c, u, known, key):
        """The same micro-step as training, inside the execution of the root; records and
        requests are dropped.  Returns (conversation, episode ended)."""
        a = proto.advance(c, u, jnp.array(False), key, known, jnp.zeros(T.N_TASKS), values)
        return a.conv, a.episode_end

    @jax.jit
    def run(params, conv, done, known, key):
        def body(carry, k):
            c, done, roots = carry
            legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
            k_pol, k_step = jax.random.split(k)
            u, _ = policy(params, k_pol, c, legal)
            at_root = ~done & (c.depth == 1)
            prim = (u >= PRIM0) & (u < DO)
            roots = roots + jnp.stack([at_root.sum(), (at_root & prim).sum()]).astype(jnp.int32)
            c2, end = jax.vmap(one, in_axes=(0, 0, None, 0))(c, u, known, jax.random.split(k_step, n_layouts))
            c = trees.where(done, c, c2)  # a finished evaluation episode stays as it ended
            return (c, done | end, roots), None

        (conv, done, roots), _ = jax.lax.scan(body, (conv, done, jnp.zeros(2, jnp.int32)),
                                              jax.random.split(key, chunk))
        return conv, done, roots

    start_jit = jax.jit(start)

    def evaluate(params, known, layout_keys, key):
        conv = start_jit(W.resets(layout_keys, main, params_layout))  # the layouts: a program shared by all
        done = jnp.zeros(n_layouts, bool)
        roots = np.zeros(2, np.int64)
        for i in range(-(-proto.decision_cap // chunk)):
            conv, done, r = run(params, conv, done, known, jax.random.fold_in(key, i))
            roots += np.asarray(r)
            if bool(jnp.all(done)):
                break
        success = np.asarray(conv.world.inventory[:, prod] >= 1)
        return Evaluation(float(success.mean()), success, np.asarray(conv.world.steps), int(roots[0]), int(roots[1]))

    return evaluate
