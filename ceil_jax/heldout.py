"""A fixed held-out set of expert-labelled states (issue: live measures of learning).

States come from the top-down expert talking its way through fresh layouts of the ``eval`` key
stream (unseen in training): at each talking decision the state, the current intention, the
legal mask (before the gate) and every decision the teacher would accept there (SPEC 4: the valid
chain and a*, or only [done] when the intention is satisfied), restricted to what the algorithm
can utter.  ``nav`` marks the states whose top-down answer is a move (the chain is empty and a*
walks): navigation is measured apart from the rest (pushes, PICKUP/USE, [done]).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import conversation as CV
from . import oracle as O
from . import scripted as PO
from . import protocol as P
from . import world as W
from .config import ActingConfig, Config
from .decisions import NOT_DO

N_WORLDS = 256  # conversations collected in parallel
STEPS = 200  # decisions per conversation (a bake_pork expert episode is about 100)
_SETS: dict = {}  # (ProtocolConfig, n, seed) -> the set, computed once per process


def expert_states(proto: P.Protocol, n: int, seed: int = 0):
    """``n`` expert-labelled states of ``proto``'s main task, as device arrays: cells uint8
    [n, 10, 10], agent int32 [n, 2], inventory uint8 [n, 19], intention int32 [n], legal bool
    [n, 30], correct bool [n, 30], nav bool [n].  Deterministic given ``seed``; computed once per
    process for each protocol sub-configuration (``Config.protocol``: two configurations equal
    there have the same held-out set, whatever their other fields), ``n`` and ``seed``."""
    key = (proto.config.protocol, n, seed)
    if key not in _SETS:
        _SETS[key] = _collect(proto, n, seed)
    return _SETS[key]


def collection_config(config: Config) -> Config:
    """The configuration the expert states are collected with: ``config``'s protocol, N_WORLDS
    conversations, the rest at the defaults (beta 1: the expert is never corrected anyway)."""
    return Config(protocol=config.protocol, acting=ActingConfig(n_worlds=N_WORLDS, bank_size=N_WORLDS))


@functools.lru_cache(maxsize=8)
def _collector(cfg: Config):
    """(protocol, jitted ``collect(state, key)``) of the collection configuration ``cfg``: built
    and compiled once per process for each configuration, whatever the seed."""
    proto = P.make(cfg)
    algo = proto.algo
    policy = PO.oracle_talker(teacher_tasks=algo.teacher_tasks)
    values = cfg.values()
    talk_mask = jnp.asarray(algo.execute if algo.silent else algo.talk) & NOT_DO

    def label(c, known):
        d = c.depth
        top, base = CV.top(c)
        chain, length, a_star, sat = O.valid_chain(c.world, top, base)
        ids = jnp.arange(P.N_DECISIONS)
        in_chain = jnp.any(ids[None, :] == chain[:, None], axis=0) & (d < P.DEPTH)
        correct = jnp.where(sat, ids == P.DONE, in_chain | (ids == P.PRIM0 + a_star))
        legal = proto.legal_one(c, known) & talk_mask
        nav = ~sat & ((length == 0) | (not algo.teacher_tasks)) & (a_star < 4)
        snap = (c.world.cells, c.world.agent, c.world.inventory, top)
        return snap, legal, correct & legal, nav, (~c.executing | algo.silent) & jnp.any(correct & legal)

    @jax.jit
    def collect(state, key):
        def body(s, k):
            k_pol, k_step = jax.random.split(k)
            rec = jax.vmap(label, in_axes=(0, None))(s.conv, s.known)
            u, gate = policy(None, k_pol, s.conv, proto.legal(s))
            s, _ = proto.micro_step(s, u, gate, k_step, values)
            return s, rec

        return jax.lax.scan(body, state, jax.random.split(key, min(STEPS, proto.decision_cap)))[1]

    return proto, collect


def _collect(proto: P.Protocol, n: int, seed: int):
    proto, collect = _collector(collection_config(proto.config))
    key = jax.random.fold_in(W.stream(jax.random.PRNGKey(seed), "eval"), 1)  # not the eval layouts' keys
    k_init, k_run = jax.random.split(key)
    state = proto.init(k_init)
    (cells, agent, inv, intent), legal, correct, nav, keep = jax.tree.map(np.asarray, collect(state, k_run))
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731  [steps, worlds, ...] -> [steps * worlds, ...]
    idx = np.flatnonzero(flat(keep))
    if len(idx) < n:
        raise ValueError(f"only {len(idx)} expert states were collected, fewer than the {n} asked for")
    pick = idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]
    return tuple(jnp.asarray(flat(x)[pick]) for x in (cells, agent, inv, intent, legal, correct, nav))
