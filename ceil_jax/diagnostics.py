"""What the research probes share (``research/README.md``): the greedy test-time trace of a
policy, the test-time evaluation with a little exploration, a replay filled by the oracle talker,
expert-labelled navigation states, and a probe's output line.  Training uses none of it.

A probe reads its policies with ``snapshots.probe_targets`` and ``snapshots.policy_params`` (a
run folder's configuration and values, or a policy file's) and passes both on: every function
here that steps the protocol takes the run's ``Values``.
"""
from __future__ import annotations

import collections
import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from . import conversation as CV
from . import evaluation as EV
from . import network as N
from . import oracle as O
from . import scripted as Pol
from . import protocol as P
from . import replay as RB
from . import tasks as T
from . import teachers as TE
from . import trees
from . import world as W
from .config import Config, Values
from .learner import choose

HIERARCHICAL = ("ceil", "ahil", "hil")  # the learners with an intention stack (what a trace reads)
_REVERSE = {P.PRIM0 + 0: P.PRIM0 + 1, P.PRIM0 + 1: P.PRIM0 + 0, P.PRIM0 + 2: P.PRIM0 + 3, P.PRIM0 + 3: P.PRIM0 + 2}


def emit(line: dict, out: str | None, echo: dict | None = None):
    """Print ``echo`` (default ``line``) as one JSON line and append ``line`` to the JSONL file
    ``out`` (its folder made where missing; None: print only).  Values JSON has no form for are
    written as ``str``."""
    print(json.dumps(line if echo is None else echo, default=str), flush=True)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "a") as f:
            f.write(json.dumps(line, default=str) + "\n")


def require_hierarchical(config: Config, path: str):
    """ValueError naming ``path``'s learner unless it is one of HIERARCHICAL."""
    if config.algo not in HIERARCHICAL:
        raise ValueError(f"the probe is for the hierarchical learners ({', '.join(HIERARCHICAL)}), {path} is {config.algo}")


def evaluation_start(proto: P.Protocol, n: int):
    """Conversations [n] at the test-time start (SPEC 4) of the first ``n`` evaluation layouts of
    ``proto``'s configuration: fresh, executing the main task at the root."""
    config = proto.config
    worlds = W.resets(EV.eval_keys(config.eval_seed, n), config.task_id, config.layout_params)
    conv = jax.vmap(proto.new_conversation)(worlds)
    return conv.replace(executing=jnp.ones(n, bool), exec_depth=jnp.ones(n, jnp.int32))


def greedy_step(proto: P.Protocol, params, known, values: Values):
    """``step(conv [n], key) -> (conv [n], episode ended bool [n], u int32 [n], top intention [n],
    accepted bool [n], legal bool [n, 30])``, compiled: each conversation takes the greedy legal
    decision ``u`` other than [do] under ``params`` (Q-values of its top intention), the top-down
    teacher judges it (``teachers.judge``), and the protocol advances one micro-step without
    exploration under ``values``.  ``known``: the learner's known set bool [19]."""
    net = N.for_config(proto.config)
    known = jnp.asarray(known, bool)

    @jax.jit
    def step(c, key):
        n = c.depth.shape[0]
        legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
        top, base = jax.vmap(CV.top)(c)
        q = N.split_q(N.apply(params, jax.vmap(W.planes)(c.world.cells, c.world.agent), c.world.inventory, top, net)[0])[0]
        u = jnp.argmax(jnp.where(legal & (jnp.arange(P.N_DECISIONS) != P.DO), q, -jnp.inf), axis=1).astype(jnp.int32)
        correct = jax.vmap(TE.judge)(c.world, top, base, u).correct
        a = jax.vmap(proto.advance, in_axes=(0, 0, None, 0, None, None, None))(
            c, u, jnp.array(False), jax.random.split(key, n), known, jnp.zeros(T.N_TASKS), values)
        return a.conv, a.episode_end, u, top, correct, legal

    return step


def trace_greedy(params, config: Config, values: Values, n_layouts: int = 100, max_decisions: int | None = None,
                 known=None) -> dict:
    """Greedy evaluation of ``params`` (hierarchical learners, no gate) on the first ``n_layouts``
    evaluation layouts, from the test-time start (``evaluation_start``), under the run's
    ``values``.  Returns success rate, the share of decisions the teacher would accept, the share
    of episodes that ran into the primitive cap, the share of moves that undo the previous move,
    the share of the decisions taken with the main task on top that are primitives (a flat walk
    under the main task instead of a push of its subtasks), and the most frequent wrong
    (intention, decision) pairs.  ``known``: the learner's known set (bool [19]; default the
    configuration's initial one)."""
    proto = P.make(config)
    n = n_layouts
    conv = evaluation_start(proto, n)
    known = proto.init(jax.random.PRNGKey(0)).known if known is None else jnp.asarray(known, bool)
    step = greedy_step(proto, params, known, values)
    done = np.zeros(n, bool)
    decisions = correct_n = moves = reversals = 0
    last_move = np.full(n, -1)
    wrong = collections.Counter()
    at_root = root_primitives = 0
    key = jax.random.PRNGKey(config.eval_seed)
    for _ in range(max_decisions or proto.decision_cap + 1):
        key, k = jax.random.split(key)
        depth = np.asarray(conv.depth)
        c2, end, u, top, correct, _ = step(conv, k)
        u, top, correct, end = map(np.asarray, (u, top, correct, end))
        live = ~done
        root = live & (depth == 1)
        at_root += int(root.sum())
        root_primitives += int((root & (u >= P.PRIM0) & (u < P.DO)).sum())
        decisions += int(live.sum())
        correct_n += int((correct & live).sum())
        for b in np.flatnonzero(live & ~correct):
            wrong[(T.NAMES[top[b]], P.DECISION_NAMES[u[b]])] += 1
        is_move = live & (u >= P.PRIM0) & (u < P.PRIM0 + 4)
        moves += int(is_move.sum())
        reversals += int(sum(_REVERSE[int(u[b])] == last_move[b] for b in np.flatnonzero(is_move)))
        last_move = np.where(is_move, u, np.where(live & (u >= P.PRIM0) & (u < P.DO), -1, last_move))
        conv = trees.where(jnp.asarray(done), conv, c2)  # finished episodes stay as they ended
        done |= end
        if done.all():
            break
    success = np.asarray(jax.vmap(W.success)(conv.world))
    steps = np.asarray(conv.world.steps)
    return {"trace_success": float(success.mean()), "decisions_accepted_by_teacher": round(correct_n / max(decisions, 1), 4),
            "episodes_at_primitive_cap": float(np.mean(steps >= proto.episode_cap)),
            "moves_undoing_previous_move": round(reversals / max(moves, 1), 4),
            "root_decisions": at_root, "root_primitive_share": round(root_primitives / max(at_root, 1), 4),
            "top_wrong": [[i, d, c] for (i, d), c in wrong.most_common(8)]}


def noisy_evaluator(config: Config, values: Values, n_layouts: int):
    """``evaluate(params, known, eps, repeat=0) -> evaluation.Evaluation``: the test-time
    evaluation (SPEC 4) on the first ``n_layouts`` evaluation layouts of ``config``, under the
    run's ``values``, where each decision is with probability ``eps`` a uniform legal one instead
    of the greedy one ([do]'s gate never opened by chance: eps_do 0).  Compiled once (``eps`` is
    traced); repeat 0 uses the training evaluator's key, repeat r > 0 another key (only eps > 0
    depends on it), so eps 0 is the recorded greedy evaluation."""
    proto = P.make(config)
    net = N.for_config(config)
    values = values.replace(eps_do=jnp.float32(0.0))

    def policy(pe, key, conv, legal):
        params, eps = pe
        q, logit = net.apply({"params": params}, jax.vmap(W.planes)(conv.world.cells, conv.world.agent),
                             conv.world.inventory, CV.intention(conv))
        q, q_com = N.split_q(q)  # (jcom 'head': J_com's values decide [do], as in training's evaluation)
        return choose(q, logit, legal, values, jnp.full(q.shape[0], eps), key, rule=config.do_rule, greedy=False,
                      q_com=q_com)[:2]

    evaluator = EV.make_evaluator(proto, policy, n_layouts)
    layouts = EV.eval_keys(config.eval_seed, n_layouts)

    def evaluate(params, known, eps: float, repeat: int = 0) -> EV.Evaluation:
        key = jax.random.PRNGKey(config.eval_seed)
        if repeat:
            key = jax.random.fold_in(key, repeat)
        return evaluator((params, jnp.float32(eps)), jnp.asarray(known, bool), layouts, key)

    return evaluate


def expert_replay(proto: P.Protocol, config: Config, values: Values, state, key, n: int):
    """(replay, protocol state, key): a replay (``replay.init``) of at least ``n`` records of the
    oracle talker's conversations (every decision correct, every label the top-down teacher's),
    rolled out 64 micro-steps at a time from the unbatched protocol ``state`` of ``config``'s
    ``n_worlds`` worlds under ``values``; the state after them, and the key after the last
    split."""
    roll = jax.jit(functools.partial(P.rollout, proto, Pol.oracle_talker(), None), static_argnums=(3,))
    insert = jax.jit(RB.insert_emission)
    rep = RB.init(n + config.n_worlds * 64)
    while int(RB.total(rep)) < n:
        key, k1, k2 = jax.random.split(key, 3)
        state, em = roll(state, k1, values, 64)
        state = proto.refresh_bank(state, k2)
        rep = insert(rep, em)
    return rep, state, key


def navigation_samples(key, n: int, intentions: np.ndarray, task: int):
    """Expert-labelled moves on fresh ``train`` layouts of ``task``: of ``n`` draws (the agent where
    ``world.reset`` puts it, an intention drawn from ``intentions`` int [k], nothing held), the ones
    whose oracle expert move (``oracle.expert_primitive``) is a move, as numpy arrays: cells
    [m, 10, 10], agent [m, 2], intention [m], move label [m] (0..3: UP, DOWN, LEFT, RIGHT)."""
    params = W.layout_params("train")
    k1, k2 = jax.random.split(key)

    def one(k, ki):
        s = W.reset(k, task, params)
        i = jnp.asarray(intentions)[jax.random.randint(ki, (), 0, len(intentions))]
        a = O.expert_primitive(s.cells, s.agent, i)
        return s.cells, s.agent, i, a

    cells, agent, intent, act = jax.jit(jax.vmap(one))(jax.random.split(k1, n), jax.random.split(k2, n))
    keep = np.asarray(act) < 4  # a move (not already on the target)
    return tuple(np.asarray(x)[keep] for x in (cells, agent, intent, act))


def shortest_moves(cells, agent, intent) -> np.ndarray:
    """bool [n, 4]: which of UP, DOWN, LEFT, RIGHT lead from ``agent`` [n, 2] on ``cells``
    [n, 10, 10] to a neighbour strictly nearer (BFS) to intention ``intent`` [n]'s own target,
    i.e. every move on some shortest path (the expert label is the first of them)."""
    def one(c, a, i):
        d = O.distance_field(c, O._OWN_OBJECT[i])
        nb = a[None, :] + O._MOVES
        return d[nb[:, 0], nb[:, 1]] < d[a[0], a[1]]

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(cells), jnp.asarray(agent), jnp.asarray(intent)))
