"""What the protocol emits (SPEC 4): fixed-shape records of one micro-step of one conversation.

  transition  a talking decision (or a [do] spanning its execution, or an frl primitive) once its
              next talking state is known: (obs, intention, legal, decision, reward, label,
              next obs, next intention, next legal, terminal), and where it sits in its episode
              (the episode's id, its discounted return before it and gamma^t), so that the
              return from it on is known once the episode ends (``replay.returns``).  It is
              emitted one talking micro-step late, when the next state's legal mask (with its
              gate) exists;
  exec        a decision taken inside an execution, tagged with the execution id;
  outcome     an ended execution: id, score f and the (obs, intention) at its [do];
  hindsight   the intention instances popped this step (SPEC 7c), one slot per stack entry: the
              state and intention where each was pushed and its label (1: completed with no
              greedy mistake of the learner's and no failed execution inside it; 0: otherwise,
              or unwound by a cap, or cut by the episode's end);
  episode     a finished episode's success, requests, cost and primitive steps;
  levels      counts of utterance levels I..IV (SPEC 2) in this step.

Every record has ``valid`` (bool): whether this micro-step produced it.  The ``legal`` masks in
records are *gated*: [do] is in them only where the gate opened.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from . import rules as R
from . import world as W
from .decisions import N_DECISIONS


@struct.dataclass
class Snapshot:
    """Compact state: cells uint8 [10, 10], agent int32 [2], inventory uint8 [19]."""

    cells: jax.Array
    agent: jax.Array
    inventory: jax.Array


def snapshot(w: W.WorldState) -> Snapshot:
    return Snapshot(w.cells, w.agent, w.inventory)


@struct.dataclass
class Transition:
    valid: jax.Array  # bool
    obs: Snapshot
    intention: jax.Array  # int32 task id
    legal: jax.Array  # bool [30], at obs (gated)
    decision: jax.Array  # int32
    reward: jax.Array  # float32: -cost (frl: +1 when the main task gets done)
    label: jax.Array  # int32 u* (instructive label), valid where has_label
    has_label: jax.Array  # bool
    next_obs: Snapshot
    next_intention: jax.Array
    next_legal: jax.Array  # bool [30], [do] legal only where the gate opened
    terminal: jax.Array  # bool
    corrected: jax.Array  # bool: the teacher's answer was applied instead of this wrong decision
    accept: jax.Array  # bool [30]: the decisions the teacher accepts as correct at obs (SPEC 4 step 3)
    episode_id: jax.Array  # int32 the episode's id, unique per learner (-1: none)
    return_before: jax.Array  # float32 the episode's discounted return before this decision, sum_k<t gamma^k r_k
    discount: jax.Array  # float32 gamma^t, t the talking decisions before this one in the episode


@struct.dataclass
class ExecRecord:
    valid: jax.Array
    obs: Snapshot
    intention: jax.Array
    legal: jax.Array
    decision: jax.Array
    exec_id: jax.Array  # int32, unique per learner


@struct.dataclass
class Outcome:
    valid: jax.Array
    exec_id: jax.Array
    score: jax.Array  # float32 f in {0, 1}
    obs: Snapshot  # at [do]
    intention: jax.Array  # the executed intention


@struct.dataclass
class Hindsight:
    """Hindsight labels of the instances popped in one step (SPEC 7c); every field has a
    leading stack axis [8] (slot k: the entry at stack index k)."""

    valid: jax.Array  # bool [8]: the entry was popped (or cut) this step
    obs: Snapshot  # [8] where it was pushed
    intention: jax.Array  # int32 [8]
    label: jax.Array  # float32 [8] in {0, 1}


@struct.dataclass
class EpisodeEnd:
    valid: jax.Array
    success: jax.Array
    requests: jax.Array  # int32
    cost: jax.Array  # float32
    steps: jax.Array  # int32 primitive steps


@struct.dataclass
class Emission:
    transition: Transition
    exec: ExecRecord
    outcome: Outcome
    hindsight: Hindsight
    episode: EpisodeEnd
    levels: jax.Array  # int32 [4]: levels I, II, III, IV
    instructive: jax.Array  # int32 instructive requests this step
    accepted: jax.Array  # int32 of those, decisions the teacher accepted as correct
    evaluative: jax.Array  # int32 evaluative requests this step
    rewards: jax.Array  # int32 frl reward requests this step
    cost: jax.Array  # float32 cost incurred this step
    stepped: jax.Array  # int32 1 where the conversation took its decision (0: held at the request limit)


def empty_transition() -> Transition:
    """An invalid transition with zero fields (the pending slot of a fresh conversation)."""
    snap = Snapshot(jnp.zeros((R.SIZE, R.SIZE), jnp.uint8), jnp.zeros(2, jnp.int32), jnp.zeros(R.N_ITEMS, jnp.uint8))
    z, f = jnp.int32(0), jnp.array(False)
    legal = jnp.zeros(N_DECISIONS, bool)
    return Transition(f, snap, z, legal, z, jnp.float32(0), z, f, snap, z, legal, f, f, legal, jnp.int32(-1),
                      jnp.float32(0), jnp.float32(1))
