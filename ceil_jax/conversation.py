"""One learner-teacher conversation (SPEC 4): a world, the intention stack and the mode
(talking, or executing an intention silently).  Functions here act on one conversation; vmap
them over a batch."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from . import tasks as T
from . import world as W
from .decisions import DEPTH, N_DECISIONS
from .records import Snapshot, Transition, empty_transition, snapshot


@struct.dataclass
class Conversation:
    """One learner-teacher conversation (vmapped over B)."""

    world: W.WorldState
    stack_task: jax.Array  # int32 [8]
    stack_base: jax.Array  # int32 [8] product count at push
    depth: jax.Array  # int32, entries on the stack
    executing: jax.Array  # bool
    exec_depth: jax.Array  # int32, the executed intention sits at index exec_depth - 1
    exec_id: jax.Array  # int32
    exec_start: jax.Array  # int32 primitive steps when the execution began
    do_obs: Snapshot
    do_intention: jax.Array
    pending: Transition  # the last talking decision, waiting for its next talking state
    push_obs: Snapshot  # [8] the state where each stack entry was pushed (the main task: the start)
    clean: jax.Array  # bool [8] no greedy mistake and no failed execution yet inside each entry
    decisions: jax.Array  # int32 this episode
    requests: jax.Array  # int32 this episode
    cost: jax.Array  # float32 this episode
    episode_id: jax.Array  # int32 unique per learner (protocol numbers them; -1: none)
    talk_return: jax.Array  # float32 the discounted return of this episode's transitions so far
    talk_discount: jax.Array  # float32 gamma^t, t the transitions so far this episode


def top(c: Conversation):
    """(intention, product count when it was pushed) at the top of one conversation's stack."""
    d = c.depth
    return c.stack_task[d - 1], c.stack_base[d - 1]


def intention(conv: Conversation):
    """The current intention of each conversation of a batch: int32 [B] (any leading axes)."""
    return jnp.take_along_axis(conv.stack_task, (conv.depth - 1)[..., None], axis=-1)[..., 0]


def new(w: W.WorldState, main: int, silent: bool) -> Conversation:
    """A fresh conversation on world ``w``: the main task alone on the stack, talking (or, for a
    ``silent`` algorithm, already executing it)."""
    empty = empty_transition()
    stack_task = jnp.full(DEPTH, -1, jnp.int32).at[0].set(main)
    push_obs = jax.tree.map(lambda x: jnp.broadcast_to(x, (DEPTH,) + x.shape), snapshot(w))
    return Conversation(
        world=w, stack_task=stack_task, stack_base=jnp.zeros(DEPTH, jnp.int32), depth=jnp.int32(1),
        executing=jnp.array(silent), exec_depth=jnp.int32(1 if silent else 0),
        exec_id=jnp.int32(-1), exec_start=jnp.int32(0), do_obs=empty.obs, do_intention=jnp.int32(main),
        pending=empty, push_obs=push_obs, clean=jnp.ones(DEPTH, bool), decisions=jnp.int32(0),
        requests=jnp.int32(0), cost=jnp.float32(0), episode_id=jnp.int32(-1), talk_return=jnp.float32(0),
        talk_discount=jnp.float32(1))


def legal(c: Conversation, known, talk_mask, exec_mask):
    """Legal decisions of one conversation *before the gate*: bool [30].  The algorithm's talk
    or execute mask (bool [30]), with tasks limited to the ``known`` ones (bool [19]) while the
    stack has room."""
    base = jnp.where(c.executing, exec_mask, talk_mask)
    task_ok = jnp.concatenate([known & (c.depth < DEPTH), jnp.ones(N_DECISIONS - T.N_TASKS, bool)])
    return base & task_ok


