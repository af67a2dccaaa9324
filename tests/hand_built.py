"""Hand-built bake_pork worlds and protocol states shared by the protocol tests."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import protocol as P
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax import world as W

N = T.index

def world(objects, agent, inventory=None, task="bake_pork") -> W.WorldState:
    """A 10x10 world: wall ring, empty interior, ``objects`` {(row, col): name}, the agent at
    ``agent``, ``inventory`` {item: count}."""
    cells = np.full((R.SIZE, R.SIZE), R.BLOCK, np.uint8)
    cells[1:-1, 1:-1] = R.EMPTY
    for (r, c), name in objects.items():
        cells[r, c] = R.OBJECT_ID[name]
    inv = np.zeros(R.N_ITEMS, np.uint8)
    for item, k in (inventory or {}).items():
        inv[R.ITEM_ID[item]] = k
    return W.WorldState(cells=jnp.asarray(cells), agent=jnp.asarray(agent, jnp.int32), inventory=jnp.asarray(inv),
                        task=jnp.int32(N(task)), steps=jnp.int32(0))


# One stone, reached from the agent at (5, 3) by going UP twice (every other first move is longer).
PORK_OBJECTS = {(1, 1): "tree", (3, 3): "stone", (2, 6): "grass", (6, 7): "pig", (7, 2): "coal",
                (8, 1): "lumbershop", (8, 8): "workspace", (1, 8): "furnace"}


def pork_world(**kw):
    return world(PORK_OBJECTS, (5, 3), **kw)


def tree_world():
    """The agent stands on a tree."""
    return world(PORK_OBJECTS, (1, 1))


def stack(worlds):
    return jax.tree.map(lambda *x: jnp.stack(x), *worlds)


def broadcast(w, n):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), w)


def known_mask(names):
    m = np.zeros(T.N_TASKS, bool)
    m[[N(k) for k in names]] = True
    return jnp.asarray(m)


def state(proto, worlds, rho=None, known=None, stack=None) -> P.ProtocolState:
    """A fresh ProtocolState over batched ``worlds`` [n_worlds]; ``stack``: optional list of
    (task id, product count at push) replacing the initial stack [main task]."""
    conv = jax.vmap(proto.new_conversation)(worlds)
    if stack is not None:
        tasks = np.full(P.DEPTH, -1, np.int32)
        bases = np.zeros(P.DEPTH, np.int32)
        for i, (t, b) in enumerate(stack):
            tasks[i], bases[i] = t, b
        n = proto.config.n_worlds
        conv = conv.replace(stack_task=jnp.asarray(np.tile(tasks, (n, 1))),
                            stack_base=jnp.asarray(np.tile(bases, (n, 1))),
                            depth=jnp.full(n, len(stack), jnp.int32))
    return P.ProtocolState(
        conv=conv,
        known=known_mask(proto.config.known_tasks) if known is None else known,
        rho=jnp.zeros(T.N_TASKS, jnp.float32) if rho is None else jnp.asarray(rho, jnp.float32),
        bank=broadcast(jax.tree.map(lambda x: x[0], worlds), 2),
        cursor=jnp.int32(0), next_exec_id=jnp.int32(0), requests=jnp.int32(0), episodes=jnp.int32(0),
        beta=jnp.float32(proto.config.beta))


make_bank_jit = jax.jit(W.make_bank, static_argnums=(3,))


def fresh_state(proto, key) -> P.ProtocolState:
    """What ``proto.init(key)`` builds, from one shared jitted ``make_bank`` (calling ``init``
    eagerly re-compiles the layout generator op by op for every new batch size: ~5-12 s)."""
    cfg = proto.config
    k_bank, k_start = jax.random.split(key)
    start = make_bank_jit(k_start, cfg.task_id, cfg.layout_params, cfg.n_worlds)
    bank = make_bank_jit(k_bank, cfg.task_id, cfg.layout_params, cfg.bank_size or 4 * cfg.n_worlds)
    return proto.start(start, bank)
