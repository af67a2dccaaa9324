"""SPEC 7b on hand-built conversations: the performance teacher's rho moves only when one of the
learner's executions ends (toward its score; a cap that cuts it is a failure), an utterance's
level is the uttered task's distance to the root of the main task's tree, and a learner's
conversations stand still at its request limit, so a lane ends at its budget exactly.  The rules
of before 7b (rho_rule='pops', level_rule='depth') are checked beside them."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import protocol as P
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax.config import Config
from hand_built import broadcast, pork_world, stack, state, tree_world

N = T.index
PRIM0, DO, DONE = P.PRIM0, P.DO, P.DONE
UP, PICKUP = PRIM0 + R.UP, PRIM0 + R.PICKUP
GET_WOOD, GET_STONE, GET_COAL, HIT_PIG = N("get_wood"), N("get_stone"), N("get_coal"), N("hit_pig")
MAKE_STONE_PICKAXE, BAKE_PORK = N("make_stone_pickaxe"), N("bake_pork")
VALUES = Config(preset="paper").values()


@functools.lru_cache(maxsize=None)
def _stepper(n_worlds, **kw):
    cfg = Config(algo="ceil", teacher="performance", n_worlds=n_worlds, bank_size=2, exec_cap=2, **kw)
    proto = P.make(cfg)
    return proto, jax.jit(proto.micro_step)


def _run(decisions, gates, worlds, rho_rule):
    """Scripted decisions [steps][B] (gates likewise) from a fresh state; rho after each step."""
    proto, step = _stepper(len(worlds), beta=0.0, rho_rule=rho_rule)
    s = state(proto, stack(worlds))
    rhos, ems = [], []
    for i, (u, g) in enumerate(zip(decisions, gates)):
        s, em = step(s, jnp.asarray(u, jnp.int32), jnp.asarray(g), jax.random.PRNGKey(i), VALUES)
        rhos.append(np.asarray(s.rho))
        ems.append(jax.device_get(em))
    return rhos, ems


def test_talking_pops_leave_rho_unchanged_under_the_executions_rule():
    # world 0 stands on a tree: get_wood pushed, picked and popped satisfied, all while talking;
    # world 1 does not: its get_wood is popped unsatisfied (beta 0: the wrong [done] is applied)
    worlds = [tree_world(), pork_world()]
    script = [[GET_WOOD, GET_WOOD], [PICKUP, PICKUP], [DONE, DONE]]
    gates = [[False, False]] * 3
    rhos, ems = _run(script, gates, worlds, "executions")
    assert ems[2].instructive.tolist() == [1, 1] and not ems[2].outcome.valid.any()
    for r in rhos:
        np.testing.assert_array_equal(r, 0.0)
    # the rule of before 7b counts both pops: one satisfied, one not, folded as one step
    rhos, _ = _run(script, gates, worlds, "pops")
    assert rhos[2][GET_WOOD] == pytest.approx((1 - 0.99 ** 2) * 0.5, abs=1e-7)


def test_an_executions_score_moves_rho_and_a_cut_execution_counts_as_failed():
    # world 0: get_wood, [do], PICKUP and [done] silently: the execution ends satisfied at step 3.
    # world 1: a talking UP, get_wood, [do], UP, PICKUP: the wood is picked by the execution's
    #   second primitive, which is also exec_cap (2): the cap cuts it at step 4 (score 1: the
    #   evaluative answer says satisfied; for rho a cut is a failure).
    # world 2 never executes.
    worlds = [tree_world(), tree_world(), pork_world()]
    script = [[GET_WOOD, UP, UP], [DO, GET_WOOD, UP], [PICKUP, DO, UP], [DONE, UP, UP], [UP, PICKUP, UP],
              [UP, UP, UP]]
    gates = [[False] * 3, [True, False, False], [False, True, False], [False] * 3, [False] * 3, [False] * 3]
    rhos, ems = _run(script, gates, worlds, "executions")
    for t in range(3):
        np.testing.assert_array_equal(rhos[t], 0.0)
    out3, out4 = ems[3].outcome, ems[4].outcome
    assert out3.valid.tolist() == [True, False, False] and out3.score[0] == 1.0 and out3.intention[0] == GET_WOOD
    assert out4.valid.tolist() == [False, True, False] and out4.score[1] == 1.0 and out4.intention[1] == GET_WOOD
    expect = np.zeros(T.N_TASKS)
    expect[GET_WOOD] = 0.01
    np.testing.assert_allclose(rhos[3], expect, atol=1e-7)
    expect[GET_WOOD] = 0.99 * 0.01  # the cut execution: a step toward 0
    np.testing.assert_allclose(rhos[4], expect, atol=1e-7)
    np.testing.assert_allclose(rhos[5], expect, atol=1e-7)
    # the rule of before 7b counts the unwound instance as satisfied
    rhos, _ = _run(script, gates, worlds, "pops")
    assert rhos[4][GET_WOOD] == pytest.approx(0.99 * 0.01 + 0.01, abs=1e-7)


def _levels(level_rule, decisions, gates, beta=1.0):
    """The level histogram of one micro-step from the stack [bake_pork, get_coal] (pork world)."""
    n = len(decisions)
    proto, step = _stepper(n, beta=beta, level_rule=level_rule)
    s = state(proto, broadcast(pork_world(), n), stack=[(BAKE_PORK, 0), (GET_COAL, 0)])
    s, em = step(s, jnp.asarray(decisions, jnp.int32), jnp.asarray(gates), jax.random.PRNGKey(0), VALUES)
    return np.asarray(em.levels)


# each decision kind from the stack [bake_pork, get_coal]; hit_pig and bake_pork are wrong pushes
# here that beta = 1 replaces by the teacher's answer: the learner's own decision is what counts
KINDS = [MAKE_STONE_PICKAXE, GET_STONE, HIT_PIG, BAKE_PORK, DO, UP, DONE]
GATES = [False, False, False, False, True, False, False]


def test_levels_by_tree_distance_for_each_decision_kind():
    lv = _levels("tree", KINDS, GATES)
    # II make_stone_pickaxe, I get_stone, III hit_pig, IV bake_pork, [do] on get_coal III, a
    # primitive I, [done] no utterance
    expect = {0: 1, 1: 0, 2: 2, 3: 3, 4: 2, 5: 0}
    for b, level in expect.items():
        np.testing.assert_array_equal(lv[b], np.eye(4, dtype=int)[level], err_msg=P.DECISION_NAMES[KINDS[b]])
    np.testing.assert_array_equal(lv[6], 0)


def test_levels_by_stack_depth_under_the_old_rule():
    lv = _levels("depth", KINDS, GATES)
    # every push lands on stack index 2 (II), [do] acts on index 1 (III), a primitive I
    for b, level in {0: 1, 1: 1, 2: 1, 3: 1, 4: 2, 5: 0}.items():
        np.testing.assert_array_equal(lv[b], np.eye(4, dtype=int)[level], err_msg=P.DECISION_NAMES[KINDS[b]])
    np.testing.assert_array_equal(lv[6], 0)


def test_decisions_inside_an_execution_are_not_utterances():
    proto, step = _stepper(1, beta=0.0, level_rule="tree")
    s = state(proto, broadcast(tree_world(), 1), stack=[(BAKE_PORK, 0), (GET_WOOD, 0)])
    s, em = step(s, jnp.asarray([DO]), jnp.asarray([True]), jax.random.PRNGKey(0), VALUES)
    assert em.levels[0].tolist() == [1, 0, 0, 0]  # [do] on get_wood, level I
    assert bool(s.conv.executing[0])
    for u in (GET_STONE, BAKE_PORK):
        s2, em = step(s, jnp.asarray([u]), jnp.asarray([False]), jax.random.PRNGKey(1), VALUES)
        assert int(s2.conv.depth[0]) == 3 and not em.levels.any()


def test_the_request_limit_holds_the_conversations_that_would_pass_it():
    proto, step = _stepper(6, beta=0.0)
    s = state(proto, broadcast(tree_world(), 6), stack=[(BAKE_PORK, 0), (GET_WOOD, 0)])
    s = s.replace(requests=jnp.int32(10))
    # worlds 0, 2, 3, 4, 5 ask one request each (a talking primitive); world 1 takes [do] (none)
    u = jnp.asarray([UP, DO, UP, UP, PICKUP, UP], jnp.int32)
    gate = jnp.asarray([False, True, False, False, False, False])
    s1, em = step(s, u, gate, jax.random.PRNGKey(0), VALUES, jnp.int32(13))
    go = [True, True, True, True, False, False]  # cumulative requests 1, 1, 2, 3, 4, 5 against 3 left
    assert int(s1.requests) == 13
    assert em.stepped.tolist() == [int(g) for g in go]
    assert em.instructive.tolist() == [1, 0, 1, 1, 0, 0] and not em.levels[4:].any()
    assert s1.conv.executing.tolist() == [False, True, False, False, False, False]
    assert s1.conv.decisions.tolist() == [1, 1, 1, 1, 0, 0]
    # the held worlds are exactly as before (world 4's PICKUP did not happen)
    held = jax.tree.map(lambda x: np.asarray(x)[4:], s1.conv)
    before = jax.tree.map(lambda x: np.asarray(x)[4:], s.conv)
    jax.tree.map(np.testing.assert_array_equal, held, before)
    # at the limit nothing moves, not even the silent execution of world 1
    s2, em = step(s1, jnp.asarray([UP, PICKUP, UP, UP, UP, UP], jnp.int32), jnp.zeros(6, bool),
                  jax.random.PRNGKey(1), VALUES, jnp.int32(13))
    assert int(s2.requests) == 13 and not em.stepped.any() and not em.exec.valid.any()
    jax.tree.map(np.testing.assert_array_equal, jax.device_get(s2.conv), jax.device_get(s1.conv))
    # without a limit (or far from it) the step is the plain one, bit for bit
    a, em_a = step(s, u, gate, jax.random.PRNGKey(0), VALUES)
    b, em_b = step(s, u, gate, jax.random.PRNGKey(0), VALUES, jnp.int32(2 ** 31 - 1))
    jax.tree.map(np.testing.assert_array_equal, jax.device_get((a, em_a)), jax.device_get((b, em_b)))
