"""The interaction protocol (SPEC 4): CEIL's Algorithm 1 as a pure, jittable, policy-agnostic
state machine.  B conversations of one learner advance in lock step; one ``micro_step`` takes one
decision per conversation.

Where each part of SPEC 4-5 lives:
  the decision space U (30 decisions)             decisions.py
  the algorithms' rows (what each may utter)      algorithms.py
  the records a micro-step emits                  records.py
  a conversation and its intention stack          conversation.py
  the teachers' answers (SPEC 5)                  teachers.py
  one decision of one conversation                ``advance`` (here)
  B conversations, known set, rho, auto-reset     ``make(config).micro_step`` (here)
  test-time evaluation                            evaluation.py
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
from . import teachers as TE
from . import trees
from . import world as W
from .algorithms import ALGORITHMS, Algorithm
from .config import Config, Values
from .conversation import Conversation
from .decisions import DECISION_NAMES, DEPTH, DO, DONE, IS_DO, N_DECISIONS, PRIM0  # noqa: F401  (the protocol's decision space)
from .records import Emission, EpisodeEnd, ExecRecord, Hindsight, Outcome, Transition, snapshot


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


class Setup(NamedTuple):
    """What ``make`` derives from a Config once (Python-level constants of one protocol)."""

    algo: Algorithm
    teacher: str
    main: int  # the main task's id
    t_star: np.ndarray  # float32 [30] level of abstraction per decision (language teacher)
    episode_cap: int
    decision_cap: int
    exec_caps: np.ndarray  # int32 [19] primitive steps an execution of each task may take
    rho_floor: float
    task_levels: np.ndarray | None  # int32 [19] level of each task (level_rule 'tree'), None: 'depth'
    judge: str = "teacher"  # hindsight_judge (config.HINDSIGHT_JUDGES)
    own_episodes: float = 0.0  # the fraction of episodes the learner's own (config.ProtocolConfig)


class Pops(NamedTuple):
    """The stack entries that one decision popped, for the performance teacher's rho."""

    task: jax.Array  # int32 [8] the stack after the decision's push
    popped: jax.Array  # bool [8] the entries popped ([done], or unwound by an execution's end)
    satisfied: jax.Array  # bool [8] whether each entry's intention was satisfied


class Advance(NamedTuple):
    """One decision of one conversation (``advance``)."""

    conv: Conversation  # after the decision, before any reset of a finished episode
    emission: Emission  # without the exec ids of executions started here (micro_step assigns them)
    pops: Pops
    started: jax.Array  # bool: the decision was [do], an execution began
    cut: jax.Array  # bool: an execution ended here by a cap (its outcome's intention was unwound)
    episode_end: jax.Array  # bool
    taught: jax.Array  # int32 the task the teacher uttered (it enters the known set), or -1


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


def advance(setup: Setup, c: Conversation, u, gate, key, known, rho, values: Values, beta=0.0, greedy=None) -> Advance:
    """One decision ``u`` of one conversation, with the gate ``gate`` (bool): the teacher judges
    a talking decision, a wrong one is replaced by the teacher's answer with probability
    ``beta``, the decision is applied, an execution or the episode may end.  ``greedy``: the
    decision the learner would have taken greedily (default ``u``); the hindsight labels judge a
    talking decision by it (SPEC 7c)."""
    algo = setup.algo
    w = c.world
    d = c.depth
    top, base = CV.top(c)
    # the legal mask after the gate: [do] only where the gate opened (what records carry)
    allowed = CV.legal(c, known, algo.talk, algo.execute) & (~jnp.asarray(IS_DO) | gate)
    obs = snapshot(w)
    talking = ~c.executing
    ok = allowed[u]

    # 1. the pending talking transition meets its next talking state
    p = c.pending
    resolve = p.valid & (p.terminal | talking | algo.silent)
    out_t = p.replace(valid=resolve, next_obs=obs, next_intention=top, next_legal=allowed)
    pending = p.replace(valid=p.valid & ~resolve)

    # 2. the teacher judges a talking decision and answers a wrong one; 3. the learner's decision
    # is applied, or with probability beta the answer to a wrong one
    ask = talking & ok & (u != DO) & (not algo.silent)
    own = own_episode(setup, c)  # an episode of the learner's own: beta 0 there
    j, u_star, cost_i, corrected = _teacher(setup, c, top, base, u, ask, key, rho, values, jnp.where(own, 0.0, beta))
    correct, accept = j.correct, j.accept
    applied = jnp.where(corrected, u_star, jnp.where(ok, u, -1))
    is_prim = (applied >= PRIM0) & (applied < DO)
    is_do, is_done = applied == DO, applied == DONE
    push, slot, stack_task, stack_base = _push(c, applied)
    # hindsight (SPEC 7c): a mistake is inside every entry on the stack; a new entry starts clean
    idx = jnp.arange(DEPTH)
    mistake = talking & ok & _greedy_mistake(setup, j, u if greedy is None else greedy, applied)
    fresh = push & (idx == slot)
    clean = jnp.where(fresh, True, c.clean & ~(mistake & (idx < d)))
    push_obs = trees.where(fresh, jax.tree.map(lambda x: jnp.broadcast_to(x, (DEPTH,) + x.shape), obs), c.push_obs)
    w2 = W.step(w, jnp.where(is_prim, applied - PRIM0, -1))
    depth2 = d + push.astype(jnp.int32) - is_done.astype(jnp.int32)
    # [do] starts executing the current intention here
    executing, exec_depth = c.executing | is_do, jnp.where(is_do, d, c.exec_depth)
    exec_start, do_obs = jnp.where(is_do, w.steps, c.exec_start), trees.where(is_do, obs, c.do_obs)
    do_intention = jnp.where(is_do, top, c.do_intention)
    decisions = c.decisions + 1

    # records of this decision
    exec_rec = ExecRecord(valid=c.executing & ok & (not algo.silent), obs=obs, intention=top, legal=allowed,
                          decision=u, exec_id=c.exec_id)
    success2 = W.success(w2)
    reward = jnp.where(u == DO, -values.cost_evaluate, -cost_i)
    if algo.silent:
        reward = jnp.where(success2 & ~W.success(w), 1.0, 0.0)
    pending = trees.where(ok & (talking | algo.silent), _transition(obs, top, allowed, u, reward, u_star, ask,
                                                                    corrected, accept), pending)

    # 4. the end of an execution: its instance popped, or a cap hit (then unwind from it up)
    exec_end, unwind, prim_cap, dec_cap, sat_all, pop_mask, depth3 = _pops(
        setup, w2, stack_task, stack_base, executing, exec_depth, exec_start, do_intention, decisions, is_done, d,
        depth2)
    score = sat_all[exec_depth - 1].astype(jnp.float32)
    outcome = Outcome(valid=exec_end, exec_id=c.exec_id, score=score, obs=do_obs, intention=do_intention)
    # a failed execution (unsatisfied when it ended, or cut by a cap) is a mistake inside the
    # executed entry and every entry below it
    failed = exec_end & ((score == 0) | unwind)
    clean = clean & ~(failed & (idx < exec_depth))
    executing = executing & ~exec_end

    # requests and costs of this step
    instructive, evaluative = ask.astype(jnp.int32), exec_end.astype(jnp.int32)
    rewards = (jnp.array(algo.silent) & is_prim).astype(jnp.int32)
    cost = jnp.where(ask, cost_i, 0.0) + jnp.where(exec_end, values.cost_evaluate, 0.0)
    requests, ep_cost = c.requests + instructive + evaluative + rewards, c.cost + cost

    # utterance levels of the learner's own talking decisions
    levels = (jnp.arange(4) == _level(setup, u, top, d)) & talking & ok & (not algo.silent) & (u != DONE)

    # 5. the end of the episode
    ep_end = (depth3 == 0) | prim_cap | dec_cap
    if algo.silent:
        ep_end = ep_end | success2
    pending = pending.replace(terminal=pending.terminal | (pending.valid & ep_end))
    hindsight = _hindsight(algo, push_obs, stack_task, clean, sat_all, pop_mask, unwind, exec_depth, depth2, depth3,
                           ep_end)
    if setup.judge == "outcome" and setup.own_episodes > 0:  # the labels of the learner's own episodes alone
        hindsight = hindsight.replace(valid=hindsight.valid & own)
    episode = EpisodeEnd(valid=ep_end, success=success2, requests=requests, cost=ep_cost, steps=w2.steps)

    c2 = c.replace(world=w2, stack_task=stack_task, stack_base=stack_base, depth=depth3, executing=executing,
                   exec_depth=exec_depth, exec_start=exec_start, do_obs=do_obs, do_intention=do_intention,
                   pending=pending, push_obs=push_obs, clean=clean, decisions=decisions, requests=requests,
                   cost=ep_cost)
    emission = Emission(transition=out_t, exec=exec_rec, outcome=outcome, hindsight=hindsight, episode=episode,
                        levels=levels.astype(jnp.int32), instructive=instructive,
                        accepted=(ask & correct).astype(jnp.int32), evaluative=evaluative,
                        rewards=rewards, cost=jnp.float32(cost), stepped=jnp.int32(1))
    taught = jnp.where(ask & (u_star < T.N_TASKS), u_star, -1)
    return Advance(conv=c2, emission=emission, pops=Pops(stack_task, pop_mask, sat_all), started=is_do,
                   cut=exec_end & unwind, episode_end=ep_end, taught=taught)


# odd uint32 weights of the start layout's 100 cell codes and 2 agent coordinates (own_episode)
_LAYOUT_HASH = (np.random.RandomState(0).randint(0, 2 ** 31, size=102).astype(np.uint32) * 2 + 1).astype(np.uint32)


def own_episode(setup: Setup, c: Conversation):
    """Whether the episode of ``c`` is one of the learner's own (bool): a hash of its start layout
    (the root's push state) falls in the first ``setup.own_episodes`` of its range.  Stateless:
    each episode's layout is drawn afresh, so episodes are chosen independently, at that rate."""
    if setup.own_episodes <= 0:
        return jnp.array(False)
    if setup.own_episodes >= 1:
        return jnp.array(True)
    codes = jnp.concatenate([c.push_obs.cells[0].reshape(-1), c.push_obs.agent[0]]).astype(jnp.uint32)  # [102]
    h = jnp.sum(codes * jnp.asarray(_LAYOUT_HASH), dtype=jnp.uint32)  # (mod 2^32), then murmur3's avalanche
    h = (h ^ (h >> 16)) * jnp.uint32(0x85EBCA6B)
    h = (h ^ (h >> 13)) * jnp.uint32(0xC2B2AE35)
    h = h ^ (h >> 16)
    return (h >> 8).astype(jnp.float32) < setup.own_episodes * 2.0 ** 24


def _transition(obs, top, legal, u, reward, u_star, ask, corrected, accept) -> Transition:
    """The talking transition a decision ``u`` starts (its next state filled in when the next
    talking decision meets it)."""
    return Transition(valid=jnp.array(True), obs=obs, intention=top, legal=legal, decision=u,
                      reward=jnp.float32(reward), label=u_star, has_label=ask, next_obs=obs, next_intention=top,
                      next_legal=legal, terminal=jnp.array(False), corrected=corrected, accept=accept)


def _teacher(setup: Setup, c: Conversation, top, base, u, ask, key, rho, values: Values, beta):
    """Steps 2-3 of a decision ``u`` on intention ``top``: the teacher's judgement
    (``teachers.Judgement``), its answer u* (u itself where correct), the instructive request's
    cost, and whether u* replaces a wrong u that was asked about (probability ``beta``)."""
    key, k_follow = jax.random.split(key)
    j = TE.judge(c.world, top, base, u)
    u_star = jnp.where(j.correct, u, TE.answer(setup.teacher, setup.algo.teacher_tasks, key, j, u, c.depth >= DEPTH,
                                               jnp.asarray(setup.t_star), rho, setup.rho_floor))
    cost_i = jnp.where(j.correct, values.cost_correct, values.cost_wrong)
    return j, u_star, cost_i, ask & ~j.correct & (jax.random.uniform(k_follow) < beta)


def _pops(setup: Setup, w2, stack_task, stack_base, executing, exec_depth, exec_start, do_intention, decisions,
          is_done, d, depth2):
    """Step 4 of a decision on the world ``w2`` it led to: whether an execution ends (its instance
    popped, or a cap hit: then the stack unwinds from it up), the episode's caps hit, which stack
    entries are satisfied and which popped.  Returns (exec_end, unwind, prim_cap, dec_cap,
    satisfied bool [8], popped bool [8], the stack's depth after)."""
    prim_cap = w2.steps >= setup.episode_cap
    dec_cap = decisions >= setup.decision_cap
    exec_end, unwind = execution_end(setup, executing, exec_depth, exec_start, do_intention, depth2, w2.steps,
                                     prim_cap | dec_cap)
    inv2 = w2.inventory.astype(jnp.int32)
    sat_all = inv2[jnp.asarray(T.PRODUCT)[jnp.clip(stack_task, 0, T.N_TASKS - 1)]] > stack_base
    idx = jnp.arange(DEPTH)
    pop_mask = (is_done & (idx == d - 1)) | (unwind & (idx >= exec_depth - 1) & (idx < depth2))
    return exec_end, unwind, prim_cap, dec_cap, sat_all, pop_mask, jnp.where(unwind, exec_depth - 1, depth2)


def _hindsight(algo, push_obs, stack_task, clean, sat_all, pop_mask, unwind, exec_depth, depth2, depth3,
               ep_end) -> Hindsight:
    """The hindsight labels (SPEC 7c) of the stack entries a decision popped, at the state where
    each was pushed: by [done] 1 if satisfied and clean; unwound by an execution's cap, or cut by
    the episode's end, 0."""
    idx = jnp.arange(DEPTH)
    unwound = unwind & (idx >= exec_depth - 1) & (idx < depth2)
    cut = ep_end & (idx < depth3)
    return Hindsight(valid=(pop_mask | cut) & algo.terms.success, obs=push_obs, intention=stack_task,
                     label=(clean & sat_all & ~unwound & ~cut).astype(jnp.float32))


def _push(c: Conversation, applied):
    """A task decision pushed onto the stack where it has room: (push bool, the slot int32, the
    stack's tasks [8], their products' counts when pushed [8])."""
    d = c.depth
    push = (applied >= 0) & (applied < T.N_TASKS) & (d < DEPTH)
    slot = jnp.minimum(d, DEPTH - 1)
    inv = c.world.inventory.astype(jnp.int32)
    base = inv[jnp.asarray(T.PRODUCT)[jnp.clip(applied, 0, T.N_TASKS - 1)]]
    return (push, slot, jnp.where(push, c.stack_task.at[slot].set(applied), c.stack_task),
            jnp.where(push, c.stack_base.at[slot].set(base), c.stack_base))


def _greedy_mistake(setup: Setup, j, g, applied):
    """Whether a talking decision counts as the learner's mistake in a hindsight label (SPEC 7c),
    judged by its greedy decision ``g``: one the teacher would reject ('teacher'), also allowing
    every move on a shortest path ('shortest'); 'outcome' judges a greedy decision that was
    applied as taken by what followed (the instance's completion), and only one not applied
    (explored past, or replaced by the teacher's answer) as 'shortest' does.  [do] is none."""
    fine = j.accept if setup.judge == "teacher" else j.on_path
    judged = ~fine[g]
    if setup.judge == "outcome":
        judged = judged & (applied != g)
    return (g != DO) & judged & (not setup.algo.silent)


def _level(setup: Setup, u, top, d):
    """The level of an utterance (0 = I .. 3 = IV): level_rule 'tree', the uttered task's distance
    to the root ([do]: the task it executes); 'depth', [do] at its intention's stack index, a push
    at the index it lands on; a primitive is I."""
    if setup.task_levels is not None:
        of_task = jnp.asarray(setup.task_levels)
        return jnp.where(u == DO, of_task[top], jnp.where(u < T.N_TASKS, of_task[jnp.clip(u, 0, T.N_TASKS - 1)], 0))
    level_of = lambda depth_index: 3 - jnp.minimum(depth_index, 3)  # noqa: E731
    return jnp.where(u == DO, level_of(d - 1), jnp.where(u < T.N_TASKS, level_of(d), 0))


def execution_end(setup: Setup, executing, exec_depth, exec_start, do_intention, depth, steps, episode_cap_hit):
    """Whether a running execution ends after this decision (SPEC 4): its instance was popped
    (the stack fell below ``exec_depth``), or a cap was hit: the episode's (``episode_cap_hit``)
    or the execution's own (primitive steps since ``exec_start`` reach the executed intention's
    cap).  Returns (ends, unwind): ``unwind`` where it ends by a cap, so the stack is unwound from
    the executed instance up."""
    exec_cap_hit = (steps - exec_start) >= jnp.asarray(setup.exec_caps)[jnp.clip(do_intention, 0, T.N_TASKS - 1)]
    popped = depth < exec_depth
    ends = executing & (not setup.algo.silent) & (popped | episode_cap_hit | exec_cap_hit)
    return ends, ends & ~popped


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
    algo, main, t_star = setup.algo, setup.main, setup.t_star
    episode_cap, decision_cap, exec_caps = setup.episode_cap, setup.decision_cap, setup.exec_caps
    bank_size = config.bank_size or 4 * config.n_worlds
    params = config.layout_params
    known0 = np.zeros(T.N_TASKS, bool)
    known0[[T.index(k) for k in config.known_tasks]] = True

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
        conv, em, started, ep_end = a.conv, a.emission, a.started, a.episode_end
        # execution ids, unique per learner
        new_ids = s.next_exec_id + jnp.cumsum(started.astype(jnp.int32)) - 1
        conv = conv.replace(exec_id=jnp.where(started, new_ids, conv.exec_id))
        em = em.replace(outcome=em.outcome.replace(exec_id=jnp.where(started, new_ids, em.outcome.exec_id)))
        # the teacher's utterances enter the known set
        known = s.known | jnp.any(a.taught[:, None] == jnp.arange(T.N_TASKS)[None, :], axis=0)
        rho = _rho(config, s.rho, em.outcome, a)
        # finished episodes restart on fresh layouts
        worlds, cursor = W.reset_done(conv.world, ep_end, s.bank, s.cursor)
        fresh = jax.vmap(new_conversation)(worlds)
        pend = conv.pending
        conv = trees.where(ep_end, fresh, conv)
        conv = conv.replace(pending=pend)
        step_requests = jnp.sum(em.instructive + em.evaluative + em.rewards)
        s = s.replace(conv=conv, known=known, rho=rho, cursor=cursor,
                      next_exec_id=s.next_exec_id + jnp.sum(started.astype(jnp.int32)),
                      requests=s.requests + step_requests, episodes=s.episodes + jnp.sum(ep_end.astype(jnp.int32)))
        return s, em

    def refresh_bank(s: ProtocolState, key) -> ProtocolState:
        return s.replace(bank=W.make_bank(key, main, params, bank_size), cursor=jnp.int32(0))

    return Protocol(config=config, algo=algo, t_star=t_star, episode_cap=episode_cap, decision_cap=decision_cap,
                    exec_cap=exec_cap, exec_caps=exec_caps, init=init, banks=banks, start=start, legal=legal,
                    micro_step=micro_step,
                    refresh_bank=refresh_bank, new_conversation=new_conversation, legal_one=legal_one,
                    advance=advance_one, own=lambda c: own_episode(setup, c))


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
