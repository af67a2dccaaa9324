"""The interaction protocol (SPEC 4): CEIL's Algorithm 1 as a pure, jittable, policy-agnostic
state machine.  B conversations of one learner advance in lock step; one ``micro_step`` takes one
decision per conversation.

Where each part of SPEC 4-5 lives:
  the decision space U (30 decisions)             decisions.py
  the algorithms' rows (what each may utter)      algorithms.py
  the records a micro-step emits                  records.py
  a conversation and its intention stack          conversation.py
  the teachers' answers (SPEC 5)                  teachers.py
  one decision of one conversation                ``advance``, conversation_step.py (its parts:
                                                  the stack, executions' ends, hindsight labels,
                                                  requests, levels, the learner's own episodes)
  a protocol's constants from a Config            ``make_setup`` (here)
  B conversations, known set, rho, auto-reset     ``make(config).micro_step`` (here)
  test-time evaluation                            evaluation.py

conversation_step.py's names (``advance``, ``Advance``, ``Pops``, ``Setup``, ``own_episode``,
``execution_end``) and the decision space's are importable from here too (``__all__``).
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from . import conversation as CV
from . import oracle as O
from . import rules as R
from . import tasks as T
from . import trees
from . import world as W
from .algorithms import ALGORITHMS, Algorithm
from .config import Config, Values
from .conversation import Conversation
from .conversation_step import Advance, Pops, Setup, advance, execution_end, own_episode
from .decisions import DECISION_NAMES, DEPTH, DO, DONE, IS_DO, N_DECISIONS, PRIM0  # the protocol's decision space
from .records import Outcome

__all__ = ["ProtocolState", "Protocol", "make_setup", "make", "rollout",  # this module's
           "Advance", "Pops", "Setup", "advance", "execution_end", "own_episode",  # conversation_step.py's
           "DECISION_NAMES", "DEPTH", "DO", "DONE", "IS_DO", "N_DECISIONS", "PRIM0"]  # decisions.py's


@struct.dataclass
class ProtocolState:
    """All conversations of one learner plus what the learner and its teacher share."""

    conv: Conversation  # batched [B]
    known: jax.Array  # bool [19]
    rho: jax.Array  # float32 [19] the performance teacher's moving success rates
    bank: W.WorldState  # batched [M] fresh layouts for auto-reset
    cursor: jax.Array  # int32 next unused bank entry
    next_exec_id: jax.Array  # int32
    requests: jax.Array  # int32 total feedback requests
    episodes: jax.Array  # int32 finished episodes
    beta: jax.Array  # float32 the chance that a wrong talking decision is replaced by the answer


class Protocol(NamedTuple):
    """Jittable functions of one configured protocol (built by ``make``)."""

    config: Config
    algo: Algorithm
    t_star: np.ndarray  # float [30] level of abstraction per decision (language teacher)
    episode_cap: int
    decision_cap: int
    exec_cap: int
    exec_caps: np.ndarray  # int [19] primitive steps an execution of each task may take
    init: Callable  # (key) -> ProtocolState
    banks: Callable  # (keys [L]) -> (starting layouts [L, n_worlds], layout banks [L, bank_size])
    start: Callable  # (starting layouts [B], bank [M]) -> ProtocolState (traceable)
    legal: Callable  # (ProtocolState) -> bool [B, 30] before the gate
    micro_step: Callable  # (ProtocolState, u [B], gate [B], key, Values, limit=None, greedy=None) -> (ProtocolState, Emission)
    refresh_bank: Callable  # (ProtocolState, key) -> ProtocolState
    new_conversation: Callable  # (WorldState) -> Conversation
    legal_one: Callable  # (Conversation, known) -> bool [30] for one conversation, before the gate
    advance: Callable  # (Conversation, u, gate, key, known, rho, values, beta=0, greedy=None) -> Advance
    own: Callable  # (Conversation) -> bool: its episode is one of the learner's own (config.own_episodes)


def make_setup(config: Config) -> tuple[Setup, int]:
    """The Python-level constants of ``config``'s protocol, and the primitive cap of an execution
    (SPEC 4).  T* and the episode cap come from the expert on the layouts the learner trains on
    (``config.layout``)."""
    algo = ALGORITHMS[config.algo]
    t_star_tasks = O.t_star(config.layout_params)
    t_star = np.concatenate([t_star_tasks, np.ones(R.N_ACTIONS), [0.0, 0.0]]).astype(np.float32)
    main = config.task_id
    episode_cap = config.episode_cap or int(round(4 * t_star_tasks[main]))
    decision_cap = config.decision_cap or 2 * episode_cap
    exec_cap = config.exec_cap or episode_cap
    # primitive steps an execution of each task may take (SPEC 4, or exec_cap_scale x T* for
    # every task but the main one, whose execution, as at test time, keeps the SPEC's cap)
    exec_caps = np.full(T.N_TASKS, exec_cap, np.int32)
    if config.exec_cap_scale is not None:
        scaled = np.maximum(1, np.round(config.exec_cap_scale * np.nan_to_num(t_star_tasks, nan=exec_cap)))
        exec_caps = np.minimum(exec_caps, scaled).astype(np.int32)
        exec_caps[main] = exec_cap
    setup = Setup(algo=algo, teacher=config.teacher, main=main, t_star=t_star, episode_cap=episode_cap,
                  decision_cap=decision_cap, exec_caps=exec_caps, rho_floor=config.rho_floor,
                  task_levels=T.tree_levels(main) if config.level_rule == "tree" else None,
                  judge=config.hindsight_judge, own_episodes=config.own_episodes)
    return setup, exec_cap


def make(config: Config) -> Protocol:
    """Build the protocol of ``config`` (computes T* and the caps once, ``make_setup``; Python-level)."""
    setup, exec_cap = make_setup(config)
    algo, main = setup.algo, setup.main
    bank_size = config.bank_size or 4 * config.n_worlds
    params = config.layout_params
    known0 = _known0(config)

    def new_conversation(w: W.WorldState) -> Conversation:
        return CV.new(w, main, algo.silent)

    def legal_one(c: Conversation, known):
        return CV.legal(c, known, algo.talk, algo.execute)

    def advance_one(c: Conversation, u, gate, key, known, rho, values: Values, beta=0.0, greedy=None) -> Advance:
        return advance(setup, c, u, gate, key, known, rho, values, beta, greedy)

    def banks(keys):
        """The starting layouts [L, n_worlds] and the first layout banks [L, bank_size] of L
        protocols from their keys [L] (world.make_banks: compiled once for all protocols)."""
        split = _split_lanes(keys, 2)
        k_bank, k_start = split[:, 0], split[:, 1]
        return (W.make_banks(k_start, main, params, config.n_worlds), W.make_banks(k_bank, main, params, bank_size))

    def start(start: W.WorldState, bank: W.WorldState) -> ProtocolState:
        """A fresh protocol state on these starting layouts [B] and bank [M] (traceable)."""
        conv = jax.vmap(new_conversation)(start)
        conv = conv.replace(episode_id=jnp.arange(config.n_worlds, dtype=jnp.int32))
        return ProtocolState(conv=conv, known=jnp.asarray(known0), rho=jnp.zeros(T.N_TASKS, jnp.float32),
                             bank=bank, cursor=jnp.int32(0), next_exec_id=jnp.int32(0), requests=jnp.int32(0),
                             episodes=jnp.int32(0), beta=jnp.float32(config.beta))

    start_jit = jax.jit(start)

    def init(key) -> ProtocolState:
        """A fresh protocol state from ``key``: its layouts from the shared layout programs, the
        rest from this protocol's own small program."""
        first, bank = banks(key[None])
        return start_jit(*jax.tree.map(lambda x: x[0], (first, bank)))

    def legal(s: ProtocolState):
        return jax.vmap(legal_one, in_axes=(0, None))(s.conv, s.known)

    def micro_step(s: ProtocolState, u, gate, key, values: Values, limit=None, greedy=None):
        """One decision per conversation.  ``limit`` (int32, optional): the learner's request
        budget; a conversation whose requests would take the total past it, and every
        conversation once the total has reached it, stands still (its state kept, its emission
        empty), so the total stops at the limit exactly.  ``greedy`` [B]: the greedy decisions
        (default ``u``), for the hindsight labels."""
        keys = jax.random.split(key, config.n_worlds)
        a = jax.vmap(advance_one, in_axes=(0, 0, 0, 0, None, None, None, None, 0))(
            s.conv, u, gate, keys, s.known, s.rho, values, s.beta, u if greedy is None else greedy)
        if limit is not None:
            a = _within(a, s, limit)
        a = _number_executions(a, s.next_exec_id)
        em, started, ep_end = a.emission, a.started, a.episode_end
        # the teacher's utterances enter the known set
        known = s.known | jnp.any(a.taught[:, None] == jnp.arange(T.N_TASKS)[None, :], axis=0)
        rho = _rho(config, s.rho, em.outcome, a)
        # finished episodes restart on fresh layouts
        conv, cursor = _restart_finished(a.conv, ep_end, s.bank, s.cursor, new_conversation)
        # episode ids: the first B episodes 0..B-1, then each new one the next in world order
        new_ids = config.n_worlds + s.episodes + jnp.cumsum(ep_end.astype(jnp.int32)) - 1
        conv = conv.replace(episode_id=jnp.where(ep_end, new_ids, conv.episode_id))
        step_requests = jnp.sum(em.instructive + em.evaluative + em.rewards)
        s = s.replace(conv=conv, known=known, rho=rho, cursor=cursor,
                      next_exec_id=s.next_exec_id + jnp.sum(started.astype(jnp.int32)),
                      requests=s.requests + step_requests, episodes=s.episodes + jnp.sum(ep_end.astype(jnp.int32)))
        return s, em

    def refresh_bank(s: ProtocolState, key) -> ProtocolState:
        return s.replace(bank=W.make_bank(key, main, params, bank_size), cursor=jnp.int32(0))

    return Protocol(config=config, algo=algo, t_star=setup.t_star, episode_cap=setup.episode_cap,
                    decision_cap=setup.decision_cap, exec_cap=exec_cap, exec_caps=setup.exec_caps, init=init,
                    banks=banks, start=start, legal=legal, micro_step=micro_step, refresh_bank=refresh_bank,
                    new_conversation=new_conversation, legal_one=legal_one, advance=advance_one,
                    own=lambda c: own_episode(setup, c))


def _known0(config: Config) -> np.ndarray:
    """The known set a learner starts with: bool [19], True at ``config.known_tasks``."""
    known0 = np.zeros(T.N_TASKS, bool)
    known0[[T.index(k) for k in config.known_tasks]] = True
    return known0


def _number_executions(a: Advance, next_exec_id) -> Advance:
    """``a`` (batched [B]) with the executions its conversations started numbered from
    ``next_exec_id`` in world order (ids unique per learner), in the conversations and outcomes."""
    started = a.started
    new_ids = next_exec_id + jnp.cumsum(started.astype(jnp.int32)) - 1
    conv = a.conv.replace(exec_id=jnp.where(started, new_ids, a.conv.exec_id))
    em = a.emission
    em = em.replace(outcome=em.outcome.replace(exec_id=jnp.where(started, new_ids, em.outcome.exec_id)))
    return a._replace(conv=conv, emission=em)


def _restart_finished(conv: Conversation, ep_end, bank: W.WorldState, cursor, new_conversation):
    """The conversations [B] with those whose episode ended (``ep_end`` bool [B]) restarted on the
    bank's next fresh layouts, each keeping its pending transition; and the bank's cursor after."""
    worlds, cursor = W.reset_done(conv.world, ep_end, bank, cursor)
    fresh = jax.vmap(new_conversation)(worlds)
    pend = conv.pending
    conv = trees.where(ep_end, fresh, conv)
    return conv.replace(pending=pend), cursor


def _rho(config: Config, rho, outcome: Outcome, a: Advance):
    """The performance teacher's rho [19] after one micro-step of every conversation: an
    exponential average over the ended executions of each task (rho_rule 'executions': score 1
    when the executed intention was satisfied and no cap cut it) or over every popped instance
    ('pops'); simultaneous ones of one task are folded in as one step of weight
    1 - (1 - rate)^n toward their mean."""
    if config.rho_rule == "executions":
        hit = (outcome.intention[:, None] == jnp.arange(T.N_TASKS)) & outcome.valid[:, None]  # [B, 19]
        won = (outcome.score > 0) & ~a.cut
        n = hit.sum(0).astype(jnp.float32)
        sat = (hit & won[:, None]).sum(0).astype(jnp.float32)
    else:
        hit = (a.pops.task[..., None] == jnp.arange(T.N_TASKS)) & a.pops.popped[..., None]  # [B, 8, 19]
        n = hit.sum((0, 1)).astype(jnp.float32)
        sat = (hit & a.pops.satisfied[..., None]).sum((0, 1)).astype(jnp.float32)
    keep = (1.0 - config.rho_rate) ** n
    return jnp.where(n > 0, keep * rho + (1 - keep) * sat / jnp.maximum(n, 1), rho)


@functools.partial(jax.jit, static_argnums=(1,))
def _split_lanes(keys, n: int):
    """``jax.random.split(k, n)`` of each key [L]: [L, n, 2] (one small program for all)."""
    return jax.vmap(lambda k: jax.random.split(k, n))(keys)


def _within(a: Advance, s: ProtocolState, limit) -> Advance:
    """``a`` with the conversations that would take the learner past ``limit`` requests held
    still: in world order, a conversation goes ahead while the requests of those before it and
    its own keep the total within the limit, and none goes once the total has reached it."""
    em = a.emission
    mine = em.instructive + em.evaluative + em.rewards  # [B]
    go = (s.requests < limit) & (s.requests + jnp.cumsum(mine) <= limit)
    em = em.replace(
        transition=em.transition.replace(valid=em.transition.valid & go),
        exec=em.exec.replace(valid=em.exec.valid & go), outcome=em.outcome.replace(valid=em.outcome.valid & go),
        hindsight=em.hindsight.replace(valid=em.hindsight.valid & go[:, None]),
        episode=em.episode.replace(valid=em.episode.valid & go), levels=em.levels * go[:, None],
        instructive=em.instructive * go, accepted=em.accepted * go, evaluative=em.evaluative * go,
        rewards=em.rewards * go, cost=jnp.where(go, em.cost, 0.0), stepped=em.stepped * go)
    return a._replace(conv=trees.where(go, a.conv, s.conv), emission=em,
                      pops=a.pops._replace(popped=a.pops.popped & go[:, None]), started=a.started & go,
                      cut=a.cut & go, episode_end=a.episode_end & go, taught=jnp.where(go, a.taught, -1))


# --- Driving the protocol with a policy ---------------------------------------------------------
# A policy is ``policy(params, key, conv, legal) -> (u int32 [B], gate bool [B])``: conv is the
# batched Conversation (its world, stack and mode), legal the bool [B, 30] mask before the gate.


def rollout(proto: Protocol, policy, params, state: ProtocolState, key, values: Values, length: int):
    """``length`` micro-steps under ``policy`` (a lax.scan; jit it with length static).
    Returns (state, Emission stacked [length, B])."""

    def body(s, k):
        k_pol, k_step = jax.random.split(k)
        u, gate = policy(params, k_pol, s.conv, proto.legal(s))
        return proto.micro_step(s, u, gate, k_step, values)

    return jax.lax.scan(body, state, jax.random.split(key, length))
