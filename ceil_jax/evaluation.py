"""Test-time evaluation (SPEC 4): the learner alone, silently executing the main task on fixed
unseen layouts from the ``eval`` key stream (disjoint from every training layout)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import tasks as T
from . import trees
from . import world as W
from .config import Values
from .protocol import Protocol


def eval_keys(seed: int, n: int):
    """Keys of ``n`` fixed evaluation layouts from the eval stream (disjoint from training)."""
    return jax.random.split(W.stream(jax.random.PRNGKey(seed), "eval"), n)


def make_evaluator(proto: Protocol, policy, n_layouts: int, chunk: int = 64):
    """Test-time evaluation (SPEC 4): from fresh unseen layouts the learner executes the main
    task silently ([do] at the root, then its own decisions under the execution mask, no
    teacher) under the episode caps.  Returns ``evaluate(params, known, layout_keys, key) ->
    (success rate, success bool [n], primitive steps int32 [n])``; deterministic given its keys.
    Pass a greedy policy (no exploration) for the paper's metric."""
    cfg = proto.config
    main = cfg.task_id
    params_layout = cfg.layout_params
    prod = T.PRODUCT[main]
    values = Values.make()  # costs only feed records, which evaluation discards

    def start(keys):
        worlds = jax.vmap(W.reset, in_axes=(0, None, None))(keys, main, params_layout)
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
            c, done = carry
            legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
            k_pol, k_step = jax.random.split(k)
            u, _ = policy(params, k_pol, c, legal)
            c2, end = jax.vmap(one, in_axes=(0, 0, None, 0))(c, u, known, jax.random.split(k_step, n_layouts))
            c = trees.where(done, c, c2)  # a finished evaluation episode stays as it ended
            return (c, done | end), None

        (conv, done), _ = jax.lax.scan(body, (conv, done), jax.random.split(key, chunk))
        return conv, done

    start_jit = jax.jit(start)

    def evaluate(params, known, layout_keys, key):
        conv = start_jit(layout_keys)
        done = jnp.zeros(n_layouts, bool)
        for i in range(-(-proto.decision_cap // chunk)):
            conv, done = run(params, conv, done, known, jax.random.fold_in(key, i))
            if bool(jnp.all(done)):
                break
        success = np.asarray(conv.world.inventory[:, prod] >= 1)
        return float(success.mean()), success, np.asarray(conv.world.steps)

    return evaluate
