"""Scripted policies for tests and benchmarks (signature of ``protocol.rollout``):
``policy(params, key, conv, legal) -> (u int32 [B], gate bool [B])``; ``params`` is unused."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import conversation as CV
from . import oracle as O
from . import protocol as P
from .decisions import NOT_DO


def _expert(c):
    top, base = CV.top(c)
    return O.valid_chain(c.world, top, base)


def oracle_talker(teacher_tasks: bool = True):
    """Always utters the top-down teacher's answer: [done] when the current intention is
    satisfied, else the chain's most abstract task (``teacher_tasks``) or a*.  Never [do]."""

    def one(c):
        chain, length, a_star, sat = _expert(c)
        say = jnp.where(teacher_tasks & (length > 0), chain[0], P.PRIM0 + a_star)
        return jnp.where(sat, P.DONE, say).astype(jnp.int32)

    def policy(params, key, conv, legal):
        u = jax.vmap(one)(conv)
        return u, jnp.zeros_like(u, bool)

    return policy


def oracle_executor():
    """[do] at the root, then the expert's primitives for the executed intention, then [done]."""

    def one(c):
        _, _, a_star, sat = _expert(c)
        inside = jnp.where(sat, P.DONE, P.PRIM0 + a_star)
        return jnp.where(c.executing, inside, P.DO).astype(jnp.int32)

    def policy(params, key, conv, legal):
        u = jax.vmap(one)(conv)
        return u, jnp.ones_like(u, bool)

    return policy


def random_policy(gate_prob: float = 0.5):
    """Uniform over the legal decisions; the gate opens with probability ``gate_prob``."""

    def policy(params, key, conv, legal):
        k_gate, k_u = jax.random.split(key)
        gate = jax.random.uniform(k_gate, legal.shape[:1]) < gate_prob
        mask = legal & NOT_DO | (legal & gate[:, None])
        u = jax.random.categorical(k_u, jnp.where(mask, 0.0, -jnp.inf), axis=-1).astype(jnp.int32)
        return u, gate

    return policy
