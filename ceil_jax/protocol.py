"""The interaction protocol (SPEC 4): CEIL's Algorithm 1 as a pure, jittable, policy-agnostic
state machine.  B conversations of one learner advance in lock step; one ``micro_step`` takes one
decision per conversation.

Decision space U (30): tasks 0..18, primitives PRIM0..PRIM0+8 (19..27), DO (28), DONE (29).

Per micro-step and conversation the protocol emits fixed-shape records (``Emission``):
  transition  a talking decision (or a [do] spanning its execution, or an frl primitive) once its
              next talking state is known: (obs, intention, legal, decision, reward, label,
              next obs, next intention, next legal, terminal).  It is emitted one talking
              micro-step late, when the next state's legal mask (with its gate) exists;
  exec        a decision taken inside an execution, tagged with the execution id;
  outcome     an ended execution: id, score f and the (obs, intention) at its [do];
  episode     a finished episode's success, requests, cost and primitive steps;
  levels      counts of utterance levels I..IV (SPEC 2) in this step.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from . import oracle as O
from . import rules as R
from . import tasks as T
from . import world as W
from .config import Config, Values

N_DECISIONS = T.N_TASKS + R.N_ACTIONS + 2  # 30
PRIM0 = T.N_TASKS  # 19
DO = PRIM0 + R.N_ACTIONS  # 28
DONE = DO + 1  # 29
DECISION_NAMES = T.NAMES + R.ACTIONS + ("[do]", "[done]")
DEPTH = T.MAX_DEPTH  # 8

_TASKS = np.arange(N_DECISIONS) < T.N_TASKS
_PRIMS = (np.arange(N_DECISIONS) >= PRIM0) & (np.arange(N_DECISIONS) < DO)
_DO = np.arange(N_DECISIONS) == DO
_DONE = np.arange(N_DECISIONS) == DONE


class Algo(NamedTuple):
    """What an algorithm's learner may do (SPEC 6 table), as data.

    talk / execute: bool [30] decisions legal when talking / inside an execution (task entries
    are further limited to known tasks); gated: [do] exists and is gated by the success head;
    teacher_tasks: the teacher may answer with tasks (fil's teacher answers with a* only);
    silent: no talking at all: each episode is one silent execution of primitives from the root,
    with one reward request per primitive and a sparse reward (frl)."""

    talk: np.ndarray
    execute: np.ndarray
    gated: bool
    teacher_tasks: bool
    silent: bool


_HIER = _TASKS | _PRIMS | _DONE
ALGORITHMS = {
    "ceil": Algo(_HIER | _DO, _HIER, True, True, False),
    "ahil": Algo(_HIER | _DO, _HIER, True, True, False),
    "hil": Algo(_HIER, _HIER, False, True, False),
    "fil": Algo(_PRIMS | _DONE, _PRIMS | _DONE, False, False, False),
    "frl": Algo(np.zeros(N_DECISIONS, bool), _PRIMS, False, False, True),
}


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
    legal: jax.Array  # bool [30], at obs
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
    episode: EpisodeEnd
    levels: jax.Array  # int32 [4]: levels I, II, III, IV
    instructive: jax.Array  # int32 instructive requests this step
    accepted: jax.Array  # int32 of those, decisions the teacher accepted as correct
    evaluative: jax.Array  # int32 evaluative requests this step
    rewards: jax.Array  # int32 frl reward requests this step
    cost: jax.Array  # float32 cost incurred this step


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
    decisions: jax.Array  # int32 this episode
    requests: jax.Array  # int32 this episode
    cost: jax.Array  # float32 this episode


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


def _empty_transition() -> Transition:
    snap = Snapshot(jnp.zeros((R.SIZE, R.SIZE), jnp.uint8), jnp.zeros(2, jnp.int32), jnp.zeros(R.N_ITEMS, jnp.uint8))
    z, f = jnp.int32(0), jnp.array(False)
    legal = jnp.zeros(N_DECISIONS, bool)
    return Transition(f, snap, z, legal, z, jnp.float32(0), z, f, snap, z, legal, f, f, legal)


class Protocol(NamedTuple):
    """Jittable functions of one configured protocol (built by ``make``)."""

    config: Config
    algo: Algo
    t_star: np.ndarray  # float [30] level of abstraction per decision (language teacher)
    episode_cap: int
    decision_cap: int
    exec_cap: int
    exec_caps: np.ndarray  # int [19] primitive steps an execution of each task may take
    init: Callable  # (key) -> ProtocolState
    legal: Callable  # (ProtocolState) -> bool [B, 30] before the gate
    micro_step: Callable  # (ProtocolState, u [B], gate [B], key, Values) -> (ProtocolState, Emission)
    refresh_bank: Callable  # (ProtocolState, key) -> ProtocolState
    new_conversation: Callable  # (WorldState) -> Conversation
    legal_one: Callable  # (Conversation, known) -> bool [30] for one conversation
    advance: Callable  # one conversation's decision (see ``make``); the evaluator reuses it


def make(config: Config) -> Protocol:
    """Build the protocol of ``config`` (computes T* and the caps once; Python-level).  T* and
    the episode cap come from the expert on the layouts the learner trains on (``config.layout``)."""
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
    bank_size = config.bank_size or 4 * config.n_worlds
    params = config.layout_params
    known0 = np.zeros(T.N_TASKS, bool)
    known0[[T.index(k) for k in config.known_tasks]] = True
    talk_mask, exec_mask = jnp.asarray(algo.talk), jnp.asarray(algo.execute)
    exec_cap_of = jnp.asarray(exec_caps)
    tstar = jnp.asarray(t_star)
    product = jnp.asarray(T.PRODUCT)

    def new_conversation(w: W.WorldState) -> Conversation:
        empty = _empty_transition()
        stack_task = jnp.full(DEPTH, -1, jnp.int32).at[0].set(main)
        return Conversation(
            world=w, stack_task=stack_task, stack_base=jnp.zeros(DEPTH, jnp.int32), depth=jnp.int32(1),
            executing=jnp.array(algo.silent), exec_depth=jnp.int32(1 if algo.silent else 0),
            exec_id=jnp.int32(-1), exec_start=jnp.int32(0), do_obs=empty.obs, do_intention=jnp.int32(main),
            pending=empty, decisions=jnp.int32(0), requests=jnp.int32(0), cost=jnp.float32(0))

    def legal_one(c: Conversation, known):
        """Legal decisions of one conversation before the gate: bool [30]."""
        base = jnp.where(c.executing, exec_mask, talk_mask)
        task_ok = jnp.concatenate([known & (c.depth < DEPTH), jnp.ones(N_DECISIONS - T.N_TASKS, bool)])
        return base & task_ok

    def teacher_choice(key, chain, length, a_star, satisfied, u, rho, full):
        """The teacher's answer u* for a wrong decision u (SPEC 5).  Candidates are what the
        learner can utter: on a full stack no task can be pushed, so the answer is a*."""
        prim = PRIM0 + a_star
        onehot = lambda i: jnp.arange(N_DECISIONS) == i  # noqa: E731
        if algo.teacher_tasks:
            chain_mask = jnp.any(jnp.arange(N_DECISIONS)[None, :] == chain[:, None], axis=0)
            tasks_ok = (length > 0) & ~full
            cand = jnp.where(tasks_ok, chain_mask, onehot(prim))
            top_down = jnp.where(tasks_ok, chain[0], prim)
        else:
            cand, top_down = onehot(prim), prim
        if config.teacher == "top_down":
            choice = top_down
        elif config.teacher == "language":
            w = 1.0 / (jnp.abs(tstar - tstar[u]) + 1.0)
            support = cand | onehot(prim)
            choice = jax.random.categorical(key, jnp.where(support, jnp.log(w), -jnp.inf))
        else:  # performance
            r = jnp.concatenate([rho, jnp.zeros(N_DECISIONS - T.N_TASKS)]) + config.rho_floor
            choice = jax.random.categorical(key, jnp.where(cand, jnp.log(r), -jnp.inf))
        return jnp.where(satisfied, DONE, choice).astype(jnp.int32)

    def advance(c: Conversation, u, gate, key, known, rho, values: Values, beta=0.0):
        """One decision of one conversation; a wrong talking decision is replaced by the teacher's
        answer with probability ``beta``.  Returns (conversation before any reset, emission
        without exec ids of new executions, pops for rho, started-execution flag, episode end,
        the task the teacher uttered or -1)."""
        key, k_follow = jax.random.split(key)
        w = c.world
        d = c.depth
        top, base = c.stack_task[d - 1], c.stack_base[d - 1]
        legal = legal_one(c, known) & (~jnp.asarray(_DO) | gate)
        obs = snapshot(w)
        talking = ~c.executing
        ok = legal[u]

        # 1. the pending talking transition meets its next talking state
        p = c.pending
        resolve = p.valid & (p.terminal | talking | algo.silent)
        out_t = p.replace(valid=resolve, next_obs=obs, next_intention=top, next_legal=legal)
        pending = p.replace(valid=p.valid & ~resolve)

        # 2. the teacher
        chain, length, a_star, satisfied = O.valid_chain(w, top, base)
        in_chain = jnp.any(chain == u)
        correct = jnp.where(satisfied, u == DONE, in_chain | (u == PRIM0 + a_star))
        dec = jnp.arange(N_DECISIONS)
        accept = jnp.where(satisfied, dec == DONE, jnp.any(dec[None, :] == chain[:, None], axis=0) | (dec == PRIM0 + a_star))
        ask = talking & ok & (u != DO) & (not algo.silent)
        u_star = jnp.where(correct, u, teacher_choice(key, chain, length, a_star, satisfied, u, rho, d >= DEPTH))
        cost_i = jnp.where(correct, values.cost_correct, values.cost_wrong)

        # 3. apply the learner's decision, or with probability beta the answer to a wrong one
        corrected = ask & ~correct & (jax.random.uniform(k_follow) < beta)
        applied = jnp.where(corrected, u_star, jnp.where(ok, u, -1))
        is_task = (applied >= 0) & (applied < T.N_TASKS)
        is_prim = (applied >= PRIM0) & (applied < DO)
        is_do, is_done = applied == DO, applied == DONE
        push = is_task & (d < DEPTH)
        slot = jnp.minimum(d, DEPTH - 1)
        inv = w.inventory.astype(jnp.int32)
        stack_task = jnp.where(push, c.stack_task.at[slot].set(applied), c.stack_task)
        stack_base = jnp.where(push, c.stack_base.at[slot].set(inv[product[jnp.clip(applied, 0, T.N_TASKS - 1)]]), c.stack_base)
        w2 = W.step(w, jnp.where(is_prim, applied - PRIM0, -1))
        depth2 = d + push.astype(jnp.int32) - is_done.astype(jnp.int32)
        executing = c.executing | is_do
        exec_depth = jnp.where(is_do, d, c.exec_depth)
        exec_start = jnp.where(is_do, w.steps, c.exec_start)
        do_obs = jax.tree.map(lambda a, b: jnp.where(is_do, a, b), obs, c.do_obs)
        do_intention = jnp.where(is_do, top, c.do_intention)
        decisions = c.decisions + 1

        # records of this decision
        exec_rec = ExecRecord(valid=c.executing & ok & (not algo.silent), obs=obs, intention=top, legal=legal,
                              decision=u, exec_id=c.exec_id)
        success2 = W.success(w2)
        reward = jnp.where(u == DO, -values.cost_evaluate, -cost_i)
        if algo.silent:
            reward = jnp.where(success2 & ~W.success(w), 1.0, 0.0)
        makes_pending = ok & (talking | algo.silent)
        pending = jax.tree.map(lambda a, b: jnp.where(makes_pending, a, b), Transition(
            valid=jnp.array(True), obs=obs, intention=top, legal=legal, decision=u,
            reward=jnp.float32(reward), label=u_star, has_label=ask, next_obs=obs, next_intention=top,
            next_legal=legal, terminal=jnp.array(False), corrected=corrected, accept=accept), pending)

        # 4. the end of an execution: its instance popped, or a cap hit (then unwind from it up)
        steps2 = w2.steps
        prim_cap = steps2 >= episode_cap
        dec_cap = decisions >= decision_cap
        exec_cap_hit = (steps2 - exec_start) >= exec_cap_of[jnp.clip(do_intention, 0, T.N_TASKS - 1)]
        popped_exec = depth2 < exec_depth
        exec_end = executing & (not algo.silent) & (popped_exec | prim_cap | dec_cap | exec_cap_hit)
        unwind = exec_end & ~popped_exec
        inv2 = w2.inventory.astype(jnp.int32)
        sat_all = inv2[product[jnp.clip(stack_task, 0, T.N_TASKS - 1)]] > stack_base  # [8]
        idx = jnp.arange(DEPTH)
        pop_mask = (is_done & (idx == d - 1)) | (unwind & (idx >= exec_depth - 1) & (idx < depth2))
        depth3 = jnp.where(unwind, exec_depth - 1, depth2)
        score = sat_all[exec_depth - 1].astype(jnp.float32)
        outcome = Outcome(valid=exec_end, exec_id=c.exec_id, score=score, obs=do_obs, intention=do_intention)
        executing = executing & ~exec_end

        # requests and costs of this step
        instructive = ask.astype(jnp.int32)
        evaluative = exec_end.astype(jnp.int32)
        rewards = (jnp.array(algo.silent) & is_prim).astype(jnp.int32)
        cost = jnp.where(ask, cost_i, 0.0) + jnp.where(exec_end, values.cost_evaluate, 0.0)
        requests = c.requests + instructive + evaluative + rewards
        ep_cost = c.cost + cost

        # utterance levels (talking only): [do] at its depth, a push where it lands, a primitive = I
        level_of = lambda depth_index: 3 - jnp.minimum(depth_index, 3)  # noqa: E731  (0 = I .. 3 = IV)
        lvl = jnp.where(u == DO, level_of(d - 1), jnp.where(u < T.N_TASKS, level_of(d), 0))
        uttered = talking & ok & (not algo.silent) & (u != DONE)
        levels = (jnp.arange(4) == lvl) & uttered

        # 5. the end of the episode
        ep_end = (depth3 == 0) | prim_cap | dec_cap
        if algo.silent:
            ep_end = ep_end | success2
        pending = pending.replace(terminal=pending.terminal | (pending.valid & ep_end))
        episode = EpisodeEnd(valid=ep_end, success=success2, requests=requests, cost=ep_cost, steps=steps2)

        c2 = c.replace(world=w2, stack_task=stack_task, stack_base=stack_base, depth=depth3, executing=executing,
                       exec_depth=exec_depth, exec_start=exec_start, do_obs=do_obs, do_intention=do_intention,
                       pending=pending, decisions=decisions, requests=requests, cost=ep_cost)
        emission = Emission(transition=out_t, exec=exec_rec, outcome=outcome, episode=episode,
                            levels=levels.astype(jnp.int32), instructive=instructive,
                            accepted=(ask & correct).astype(jnp.int32), evaluative=evaluative,
                            rewards=rewards, cost=jnp.float32(cost))
        pops = (stack_task, pop_mask, sat_all)
        taught = jnp.where(ask & (u_star < T.N_TASKS), u_star, -1)
        return c2, emission, pops, is_do, ep_end, taught

    def init(key) -> ProtocolState:
        k_bank, k_start = jax.random.split(key)
        start = W.make_bank(k_start, main, params, config.n_worlds)
        bank = W.make_bank(k_bank, main, params, bank_size)
        conv = jax.vmap(new_conversation)(start)
        return ProtocolState(conv=conv, known=jnp.asarray(known0), rho=jnp.zeros(T.N_TASKS, jnp.float32),
                             bank=bank, cursor=jnp.int32(0), next_exec_id=jnp.int32(0), requests=jnp.int32(0),
                             episodes=jnp.int32(0), beta=jnp.float32(config.beta))

    def legal(s: ProtocolState):
        return jax.vmap(legal_one, in_axes=(0, None))(s.conv, s.known)

    def micro_step(s: ProtocolState, u, gate, key, values: Values):
        keys = jax.random.split(key, config.n_worlds)
        conv, em, (ptask, pmask, psat), started, ep_end, taught = jax.vmap(
            advance, in_axes=(0, 0, 0, 0, None, None, None, None))(s.conv, u, gate, keys, s.known, s.rho, values,
                                                                   s.beta)
        # execution ids, unique per learner
        new_ids = s.next_exec_id + jnp.cumsum(started.astype(jnp.int32)) - 1
        conv = conv.replace(exec_id=jnp.where(started, new_ids, conv.exec_id))
        em = em.replace(outcome=em.outcome.replace(exec_id=jnp.where(started, new_ids, em.outcome.exec_id)))
        # the teacher's utterances enter the known set
        known = s.known | jnp.any(taught[:, None] == jnp.arange(T.N_TASKS)[None, :], axis=0)
        # rho: exponential average over every popped instance (simultaneous pops of one task are
        # folded in as one step of weight 1 - (1 - rate)^n toward their mean)
        hit = (ptask[..., None] == jnp.arange(T.N_TASKS)) & pmask[..., None]  # [B, 8, 19]
        n = hit.sum((0, 1)).astype(jnp.float32)
        sat = (hit & psat[..., None]).sum((0, 1)).astype(jnp.float32)
        keep = (1.0 - config.rho_rate) ** n
        rho = jnp.where(n > 0, keep * s.rho + (1 - keep) * sat / jnp.maximum(n, 1), s.rho)
        # finished episodes restart on fresh layouts
        worlds, cursor = W.reset_done(conv.world, ep_end, s.bank, s.cursor)
        fresh = jax.vmap(new_conversation)(worlds)
        pend = conv.pending
        conv = jax.tree.map(lambda a, b: jnp.where(ep_end.reshape(ep_end.shape + (1,) * (a.ndim - 1)), a, b), fresh, conv)
        conv = conv.replace(pending=pend)
        step_requests = jnp.sum(em.instructive + em.evaluative + em.rewards)
        s = s.replace(conv=conv, known=known, rho=rho, cursor=cursor,
                      next_exec_id=s.next_exec_id + jnp.sum(started.astype(jnp.int32)),
                      requests=s.requests + step_requests, episodes=s.episodes + jnp.sum(ep_end.astype(jnp.int32)))
        return s, em

    def refresh_bank(s: ProtocolState, key) -> ProtocolState:
        return s.replace(bank=W.make_bank(key, main, params, bank_size), cursor=jnp.int32(0))

    return Protocol(config=config, algo=algo, t_star=t_star, episode_cap=episode_cap, decision_cap=decision_cap,
                    exec_cap=exec_cap, exec_caps=exec_caps, init=jax.jit(init), legal=legal, micro_step=micro_step, refresh_bank=refresh_bank,
                    new_conversation=new_conversation, legal_one=legal_one, advance=advance)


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
        c2, _, _, _, end, _ = proto.advance(c, u, jnp.array(False), key, known, jnp.zeros(T.N_TASKS), values)
        return c2, end

    @jax.jit
    def run(params, conv, done, known, key):
        def body(carry, k):
            c, done = carry
            legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
            k_pol, k_step = jax.random.split(k)
            u, _ = policy(params, k_pol, c, legal)
            c2, end = jax.vmap(one, in_axes=(0, 0, None, 0))(c, u, known, jax.random.split(k_step, n_layouts))
            c = jax.tree.map(lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), b, a), c2, c)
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
