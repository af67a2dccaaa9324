"""One decision of one conversation (SPEC 4, 5, 7c): ``advance`` and its parts, pure and
jittable; ``protocol.make`` runs it on B conversations in lock step (``micro_step``).

  the constants of one protocol (``Setup``)          what ``protocol.make_setup`` derives once
  the pending transition meets its next state        ``_resolve``
  the teacher's judgement and answer (steps 2-3)     ``_teacher`` (on teachers.py)
  the stack push and the hindsight marks             ``_push``, ``_mark``, ``_greedy_mistake``
  an execution's start and end (step 4)              ``_start_execution``, ``execution_end``, ``_pops``
  rewards, requests and costs of the decision        ``_reward``, ``_requests``
  utterance levels                                   ``_level``
  the hindsight labels (SPEC 7c), the episode's end  ``_hindsight``, ``_episode_ends``
  the learner's own episodes                         ``own_episode``
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import conversation as CV
from . import tasks as T
from . import teachers as TE
from . import trees
from . import world as W
from .algorithms import Algorithm
from .config import Values
from .conversation import Conversation
from .decisions import DEPTH, DO, DONE, IS_DO, PRIM0
from .records import Emission, EpisodeEnd, ExecRecord, Hindsight, Outcome, Transition, snapshot


class Setup(NamedTuple):
    """What ``protocol.make_setup`` derives from a Config once (Python-level constants of one protocol)."""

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


def advance(setup: Setup, c: Conversation, u, gate, key, known, rho, values: Values, beta=0.0, greedy=None) -> Advance:
    """One decision ``u`` of one conversation, with the gate ``gate`` (bool): the teacher judges
    a talking decision, a wrong one is replaced by the teacher's answer with probability
    ``beta``, the decision is applied, an execution or the episode may end.  ``greedy``: the
    decision the learner would have taken greedily (default ``u``); the hindsight labels judge a
    talking decision by it (SPEC 7c)."""
    algo = setup.algo
    w, d = c.world, c.depth
    top, base = CV.top(c)
    # the legal mask after the gate: [do] only where the gate opened (what records carry)
    allowed = CV.legal(c, known, algo.talk, algo.execute) & (~jnp.asarray(IS_DO) | gate)
    obs = snapshot(w)
    talking = ~c.executing
    ok = allowed[u]

    # 1. the pending talking transition meets its next talking state
    out_t, pending = _resolve(algo, c.pending, talking, obs, top, allowed)

    # 2. the teacher judges a talking decision and answers a wrong one; 3. the learner's decision
    # is applied, or with probability beta the answer to a wrong one
    ask = talking & ok & (u != DO) & (not algo.silent)
    own = own_episode(setup, c)  # an episode of the learner's own: beta 0 there
    j, u_star, cost_i, corrected = _teacher(setup, c, top, base, u, ask, key, rho, values, jnp.where(own, 0.0, beta))
    applied = jnp.where(corrected, u_star, jnp.where(ok, u, -1))
    is_prim = (applied >= PRIM0) & (applied < DO)
    is_do, is_done = applied == DO, applied == DONE
    push, slot, stack_task, stack_base = _push(c, applied)
    mistake = talking & ok & _greedy_mistake(setup, j, u if greedy is None else greedy, applied)
    clean, push_obs = _mark(c, obs, push, slot, mistake)
    w2 = W.step(w, jnp.where(is_prim, applied - PRIM0, -1))
    depth2 = d + push.astype(jnp.int32) - is_done.astype(jnp.int32)
    executing, exec_depth, exec_start, do_obs, do_intention = _start_execution(c, is_do, obs, top)
    decisions = c.decisions + 1

    # records of this decision
    exec_rec = ExecRecord(valid=c.executing & ok & (not algo.silent), obs=obs, intention=top, legal=allowed,
                          decision=u, exec_id=c.exec_id)
    success2 = W.success(w2)
    reward = _reward(algo, u, cost_i, values, w, success2)
    new_t = ok & (talking | algo.silent)
    pending = trees.where(new_t, _transition(obs, top, allowed, u, reward, u_star, ask, corrected, j.accept,
                                             c.episode_id, c.talk_return, c.talk_discount), pending)
    talk_return = jnp.where(new_t, c.talk_return + c.talk_discount * reward, c.talk_return)
    talk_discount = jnp.where(new_t, c.talk_discount * values.gamma, c.talk_discount)

    # 4. the end of an execution: its instance popped, or a cap hit (then unwind from it up)
    exec_end, unwind, prim_cap, dec_cap, sat_all, pop_mask, depth3 = _pops(
        setup, w2, stack_task, stack_base, executing, exec_depth, exec_start, do_intention, decisions, is_done, d,
        depth2)
    score = sat_all[exec_depth - 1].astype(jnp.float32)
    outcome = Outcome(valid=exec_end, exec_id=c.exec_id, score=score, obs=do_obs, intention=do_intention)
    clean = _mark_failed(clean, exec_end, unwind, score, exec_depth)
    executing = executing & ~exec_end

    # requests and costs of this step; utterance levels of the learner's own talking decisions
    instructive, evaluative, rewards, cost = _requests(algo, ask, exec_end, is_prim, cost_i, values)
    requests, ep_cost = c.requests + instructive + evaluative + rewards, c.cost + cost
    levels = (jnp.arange(4) == _level(setup, u, top, d)) & talking & ok & (not algo.silent) & (u != DONE)

    # 5. the end of the episode
    ep_end = _episode_ends(algo, depth3, prim_cap, dec_cap, success2)
    pending = pending.replace(terminal=pending.terminal | (pending.valid & ep_end))
    hindsight = _hindsight(setup, own, push_obs, stack_task, clean, sat_all, pop_mask, unwind, exec_depth, depth2,
                           depth3, ep_end)
    episode = EpisodeEnd(valid=ep_end, success=success2, requests=requests, cost=ep_cost, steps=w2.steps)

    c2 = c.replace(world=w2, stack_task=stack_task, stack_base=stack_base, depth=depth3, executing=executing,
                   exec_depth=exec_depth, exec_start=exec_start, do_obs=do_obs, do_intention=do_intention,
                   pending=pending, push_obs=push_obs, clean=clean, decisions=decisions, requests=requests,
                   cost=ep_cost, talk_return=talk_return, talk_discount=talk_discount)
    emission = Emission(transition=out_t, exec=exec_rec, outcome=outcome, hindsight=hindsight, episode=episode,
                        levels=levels.astype(jnp.int32), instructive=instructive,
                        accepted=(ask & j.correct).astype(jnp.int32), evaluative=evaluative,
                        rewards=rewards, cost=jnp.float32(cost), stepped=jnp.int32(1))
    taught = jnp.where(ask & (u_star < T.N_TASKS), u_star, -1)
    return Advance(conv=c2, emission=emission, pops=Pops(stack_task, pop_mask, sat_all), started=is_do,
                   cut=exec_end & unwind, episode_end=ep_end, taught=taught)


def _resolve(algo: Algorithm, p: Transition, talking, obs, top, allowed) -> tuple[Transition, Transition]:
    """Step 1: the pending talking transition ``p`` meets the next talking state (``obs``, ``top``,
    the gated legal mask ``allowed`` [30]) where it resolves.  Returns (the transition emitted,
    the pending one kept)."""
    resolve = p.valid & (p.terminal | talking | algo.silent)
    out_t = p.replace(valid=resolve, next_obs=obs, next_intention=top, next_legal=allowed)
    return out_t, p.replace(valid=p.valid & ~resolve)


def _mark(c: Conversation, obs, push, slot, mistake):
    """The hindsight marks (SPEC 7c) after a decision: a mistake is inside every entry on the
    stack, a newly pushed entry starts clean at the state ``obs``.  Returns (clean bool [8],
    push_obs Snapshot [8])."""
    idx = jnp.arange(DEPTH)
    fresh = push & (idx == slot)
    clean = jnp.where(fresh, True, c.clean & ~(mistake & (idx < c.depth)))
    push_obs = trees.where(fresh, jax.tree.map(lambda x: jnp.broadcast_to(x, (DEPTH,) + x.shape), obs), c.push_obs)
    return clean, push_obs


def _mark_failed(clean, exec_end, unwind, score, exec_depth):
    """``clean`` bool [8] after a failed execution (unsatisfied when it ended, or cut by a cap): a
    mistake inside the executed entry and every entry below it."""
    failed = exec_end & ((score == 0) | unwind)
    return clean & ~(failed & (jnp.arange(DEPTH) < exec_depth))


def _start_execution(c: Conversation, is_do, obs, top):
    """[do] starts executing the current intention ``top`` at the state ``obs``: (executing,
    exec_depth, exec_start, do_obs, do_intention) after the decision."""
    executing, exec_depth = c.executing | is_do, jnp.where(is_do, c.depth, c.exec_depth)
    exec_start, do_obs = jnp.where(is_do, c.world.steps, c.exec_start), trees.where(is_do, obs, c.do_obs)
    return executing, exec_depth, exec_start, do_obs, jnp.where(is_do, top, c.do_intention)


def _reward(algo: Algorithm, u, cost_i, values: Values, w, success2):
    """The reward of a decision ``u`` (float32): minus its request's cost; for a silent algorithm
    (frl) 1 where the world ``w`` became a success (``success2``), else 0."""
    reward = jnp.where(u == DO, -values.cost_evaluate, -cost_i)
    if algo.silent:
        reward = jnp.where(success2 & ~W.success(w), 1.0, 0.0)
    return reward


def _requests(algo: Algorithm, ask, exec_end, is_prim, cost_i, values: Values):
    """The feedback requests of a decision (instructive, evaluative, rewards: int32 each) and their
    cost (float32)."""
    instructive, evaluative = ask.astype(jnp.int32), exec_end.astype(jnp.int32)
    rewards = (jnp.array(algo.silent) & is_prim).astype(jnp.int32)
    cost = jnp.where(ask, cost_i, 0.0) + jnp.where(exec_end, values.cost_evaluate, 0.0)
    return instructive, evaluative, rewards, cost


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


def _transition(obs, top, legal, u, reward, u_star, ask, corrected, accept, episode_id, return_before,
                discount) -> Transition:
    """The talking transition a decision ``u`` starts (its next state filled in when the next
    talking decision meets it), with its episode's id, the episode's discounted return before it
    and gamma^t."""
    return Transition(valid=jnp.array(True), obs=obs, intention=top, legal=legal, decision=u,
                      reward=jnp.float32(reward), label=u_star, has_label=ask, next_obs=obs, next_intention=top,
                      next_legal=legal, terminal=jnp.array(False), corrected=corrected, accept=accept,
                      episode_id=episode_id, return_before=jnp.float32(return_before), discount=jnp.float32(discount))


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


def _hindsight(setup: Setup, own, push_obs, stack_task, clean, sat_all, pop_mask, unwind, exec_depth, depth2, depth3,
               ep_end) -> Hindsight:
    """The hindsight labels (SPEC 7c) of the stack entries a decision popped, at the state where
    each was pushed: by [done] 1 if satisfied and clean; unwound by an execution's cap, or cut by
    the episode's end, 0.  hindsight_judge 'outcome' with own episodes: those of the learner's
    own episodes (``own``) alone."""
    idx = jnp.arange(DEPTH)
    unwound = unwind & (idx >= exec_depth - 1) & (idx < depth2)
    cut = ep_end & (idx < depth3)
    hindsight = Hindsight(valid=(pop_mask | cut) & setup.algo.terms.success, obs=push_obs, intention=stack_task,
                          label=(clean & sat_all & ~unwound & ~cut).astype(jnp.float32))
    if setup.judge == "outcome" and setup.own_episodes > 0:  # the labels of the learner's own episodes alone
        hindsight = hindsight.replace(valid=hindsight.valid & own)
    return hindsight


def _episode_ends(algo: Algorithm, depth3, prim_cap, dec_cap, success2):
    """Whether the episode ends after a decision (bool): its stack emptied (``depth3`` 0), a cap
    hit, or, for a silent algorithm (frl), the world a success."""
    ep_end = (depth3 == 0) | prim_cap | dec_cap
    if algo.silent:
        ep_end = ep_end | success2
    return ep_end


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
