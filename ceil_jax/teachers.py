"""The three simulated teachers (SPEC 5): the answer u* to a wrong decision.

Every teacher answers from the valid chain of the current intention (its unsatisfied
sub-intentions, most abstract first), a* (the expert's next primitive) and whether the intention
is satisfied ([done] then).  They differ in which candidate they pick:

  top_down     the most abstract valid intention (chain[0]), else a*;
  language     a candidate (or a*) with probability proportional to 1 / (|T*(u') - T*(u)| + 1):
               answers near the level of abstraction of the learner's own wrong decision u;
  performance  a candidate with probability proportional to rho(u') + rho_floor: intentions the
               learner executes well (moving average of their scores) are preferred.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import oracle as O
from . import tasks as T
from .config import TEACHERS
from .decisions import DONE, N_DECISIONS, PRIM0



class Judgement(NamedTuple):
    """The teacher's view of one decision at the current intention (SPEC 4 step 3)."""

    correct: jax.Array  # bool: u is accepted
    accept: jax.Array  # bool [30]: every decision the teacher would accept here
    chain: jax.Array  # int32 [8] the valid chain, most abstract first (padded with -1)
    length: jax.Array  # int32 entries of the chain
    a_star: jax.Array  # int32 the expert's next primitive (0..8)
    satisfied: jax.Array  # bool: the intention is done ([done] is the only correct decision)
    on_path: jax.Array  # bool [30]: ``accept`` with every primitive on a shortest path to a*'s target


def judge(w, top, base, u) -> Judgement:
    """Judge decision ``u`` of one conversation at intention ``top`` (pushed when its product
    count was ``base``): correct when it is [done] on a satisfied intention, otherwise a task of
    the valid chain or a*."""
    top = jnp.asarray(top, jnp.int32)
    chain, length, deepest = O.chain_of(w.inventory, top)
    prims, a_star = O.shortest_moves(w.cells, w.agent, deepest)
    satisfied = w.inventory[jnp.asarray(T.PRODUCT)[top]].astype(jnp.int32) > base
    in_chain = jnp.any(chain == u)
    correct = jnp.where(satisfied, u == DONE, in_chain | (u == PRIM0 + a_star))
    dec = jnp.arange(N_DECISIONS)
    tasks = jnp.any(dec[None, :] == chain[:, None], axis=0)
    accept = jnp.where(satisfied, dec == DONE, tasks | (dec == PRIM0 + a_star))
    on_path = jnp.where(satisfied, dec == DONE, tasks | jnp.concatenate(
        [jnp.zeros(PRIM0, bool), prims, jnp.zeros(N_DECISIONS - PRIM0 - prims.shape[0], bool)]))
    return Judgement(correct, accept, chain, length, a_star, satisfied, on_path)


def answer(teacher: str, teacher_tasks: bool, key, j: Judgement, u, full, tstar, rho, rho_floor: float):
    """The teacher's answer u* (int32) for a wrong decision ``u`` of one conversation, from its
    judgement ``j``: ``full``: the stack is full, so no task can be pushed and the answer is a*;
    ``tstar`` float [30]: levels of abstraction (language); ``rho`` float [19]: the performance
    teacher's success rates.  ``teacher_tasks`` False (fil): a* only."""
    chain, length, a_star, satisfied = j.chain, j.length, j.a_star, j.satisfied
    prim = PRIM0 + a_star
    onehot = lambda i: jnp.arange(N_DECISIONS) == i  # noqa: E731
    if teacher_tasks:
        chain_mask = jnp.any(jnp.arange(N_DECISIONS)[None, :] == chain[:, None], axis=0)
        tasks_ok = (length > 0) & ~full
        cand = jnp.where(tasks_ok, chain_mask, onehot(prim))
        top_down = jnp.where(tasks_ok, chain[0], prim)
    else:
        cand, top_down = onehot(prim), prim
    if teacher == "top_down":
        choice = top_down
    elif teacher == "language":
        w = 1.0 / (jnp.abs(tstar - tstar[u]) + 1.0)
        support = cand | onehot(prim)
        choice = jax.random.categorical(key, jnp.where(support, jnp.log(w), -jnp.inf))
    elif teacher == "performance":
        r = jnp.concatenate([rho, jnp.zeros(N_DECISIONS - T.N_TASKS)]) + rho_floor
        choice = jax.random.categorical(key, jnp.where(cand, jnp.log(r), -jnp.inf))
    else:
        raise ValueError(f"teacher must be one of {TEACHERS}, got {teacher!r}")
    return jnp.where(satisfied, DONE, choice).astype(jnp.int32)
