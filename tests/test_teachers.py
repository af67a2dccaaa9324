"""The teachers (SPEC 5) against independent expectations, on hand-built worlds:

1. the teachers' answers: top_down is deterministic, the pragmatic teachers' empirical answer
   frequencies over thousands of identical conversations match distributions computed here in
   NumPy from the SPEC 5 formulas, and a satisfied intention is always answered with [done];
2. the performance teacher's rho under the rule of before SPEC 7b (rho_rule='pops'):
   hand-computed exponential averages over popped instances, talking and executing, including
   the documented folding of simultaneous pops (the executions rule of 7b:
   test_protocol_signals.py).

Worlds are hand-built where the expected answer depends on the map, so these tests do not depend
on the layout generator.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import oracle as O
from ceil_jax import protocol as P
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax.config import TEACHERS, Config

N = T.index
PRIM0, DO, DONE, ND = P.PRIM0, P.DO, P.DONE, P.N_DECISIONS
UP, PICKUP, USE_4 = PRIM0 + R.UP, PRIM0 + R.PICKUP, PRIM0 + R.ACTION_ID["USE_4"]
GET_WOOD, GET_STONE, GET_COAL = N("get_wood"), N("get_stone"), N("get_coal")
MAKE_STONE_PICKAXE = N("make_stone_pickaxe")
GET_IRON, BAKE_PORK = N("get_iron"), N("bake_pork")

B_FREQ = 4000  # conversations per frequency test
Z = 4.5  # tolerance of a frequency, in standard errors


from hand_built import broadcast as _broadcast, known_mask as _known_mask  # noqa: E402
from hand_built import pork_world as _pork_world, state as _state, tree_world as _tree_world  # noqa: E402


@functools.lru_cache(maxsize=None)
def _stepper(cfg: Config):
    proto = P.make(cfg)
    return proto, jax.jit(proto.micro_step)


def _freq_proto(teacher, algo="ceil"):
    # exec_cap=2 only matters inside executions (the rho tests share the performance one); beta=0:
    # the scripted decisions are applied as they are (Algorithm 1), wrong ones included
    # rho_rule='pops': section 2 checks the rule of SPEC 5 before 7b (tests/test_protocol_signals.py
    # checks the executions rule); the answers of section 1 do not depend on it
    return _stepper(Config(algo=algo, teacher=teacher, n_worlds=B_FREQ, bank_size=2, exec_cap=2, beta=0.0,
                           rho_rule="pops"))


def _full(x, n=B_FREQ, dtype=jnp.int32):
    return jnp.full(n, x, dtype)


VALUES = Config(preset="paper").values()


def _assert_frequencies(labels, expected, z=Z):
    """Each decision's empirical frequency within ``z`` standard errors of ``expected``
    {decision: probability}; nothing outside its support."""
    labels = np.asarray(labels)
    n = labels.size
    got = {int(k): int(v) for k, v in zip(*np.unique(labels, return_counts=True))}
    outside = {P.DECISION_NAMES[k]: v for k, v in got.items() if k not in expected}
    assert not outside, f"answers outside the support {[P.DECISION_NAMES[k] for k in expected]}: {outside}"
    assert abs(sum(expected.values()) - 1.0) < 1e-9
    for u, p in expected.items():
        f = got.get(u, 0) / n
        tol = z * math.sqrt(p * (1 - p) / n)
        assert abs(f - p) <= tol, (f"{P.DECISION_NAMES[u]}: frequency {f:.4f} vs expected {p:.4f} "
                                   f"(tolerance {tol:.4f}); all counts {got}")


def _pork_chain():
    """The valid chain and a* of a fresh bake_pork instance in the hand-built world."""
    chain, length, a_star, sat = jax.device_get(O.valid_chain(_pork_world(), BAKE_PORK, 0))
    chain = [int(c) for c in chain[: int(length)]]
    assert chain == [GET_COAL, MAKE_STONE_PICKAXE, GET_STONE] and not sat
    assert int(a_star) == R.UP  # hand-computed: the only stone is two cells up
    return chain, PRIM0 + int(a_star)


# --- 1. the teachers' answers ------------------------------------------------------------------------

def test_t_star_table_has_the_spec_shape():
    proto, _ = _freq_proto("language")
    ts = np.asarray(proto.t_star)
    assert ts.shape == (ND,)
    np.testing.assert_allclose(ts[: T.N_TASKS], O.t_star(), rtol=1e-6)
    np.testing.assert_array_equal(ts[PRIM0:DO], 1.0)
    assert ts[DONE] == 0.0  # the task entries' values: tests/test_oracle.py


@pytest.mark.parametrize("wrong", [GET_IRON, USE_4, DONE], ids=["get_iron", "USE_4", "done"])
def test_language_teacher_answer_frequencies(wrong):
    proto, step = _freq_proto("language")
    chain, a_star = _pork_chain()
    ts = np.asarray(proto.t_star, np.float64)
    support = chain + [a_star]
    w = 1.0 / (np.abs(ts[support] - ts[wrong]) + 1.0)
    expected = dict(zip(support, w / w.sum()))

    s = _state(proto, _broadcast(_pork_world(), B_FREQ))
    s1, em1 = step(s, _full(wrong), _full(False, dtype=bool), jax.random.PRNGKey(11), VALUES)
    assert np.all(np.asarray(em1.instructive) == 1)
    np.testing.assert_allclose(np.asarray(em1.cost), 0.05, rtol=1e-6)  # a wrong decision
    assert not np.any(np.asarray(em1.transition.valid))  # emitted one talking step late
    pend = jax.device_get(s1.conv.pending)
    assert np.all(pend.valid) and np.all(pend.has_label) and np.all(pend.decision == wrong)
    _assert_frequencies(pend.label, expected)

    # the label of step 1 travels in the transition emitted at step 2
    s2, em2 = step(s1, _full(USE_4), _full(False, dtype=bool), jax.random.PRNGKey(12), VALUES)
    tr = jax.device_get(em2.transition)
    assert np.all(tr.valid) and np.all(tr.has_label)
    np.testing.assert_array_equal(tr.label, pend.label)
    np.testing.assert_array_equal(tr.decision, wrong)
    np.testing.assert_allclose(tr.reward, -0.05, rtol=1e-6)
    np.testing.assert_array_equal(tr.intention, BAKE_PORK)
    np.testing.assert_array_equal(tr.terminal, wrong == DONE)  # [done] at the root ends the episode


def test_language_teacher_frequencies_change_with_the_learners_utterance():
    """Power check: the teacher's answers to the wrong utterances GET_IRON and DONE follow clearly
    different distributions, and the frequency test tells them apart: each sample is refused
    against the other utterance's distribution and against the uniform one."""
    proto, step = _freq_proto("language")
    chain, a_star = _pork_chain()
    ts = np.asarray(proto.t_star, np.float64)
    support = chain + [a_star]

    def expected(u):
        w = 1.0 / (np.abs(ts[support] - ts[u]) + 1.0)
        return dict(zip(support, w / w.sum()))

    s = _state(proto, _broadcast(_pork_world(), B_FREQ))
    labels = {}
    for i, u in enumerate((GET_IRON, DONE)):
        s1, _ = step(s, _full(u), _full(False, dtype=bool), jax.random.PRNGKey(13 + i), VALUES)
        labels[u] = np.asarray(s1.conv.pending.label)
    freq = {u: np.array([(lab == d).mean() for d in support]) for u, lab in labels.items()}
    assert np.max(np.abs(freq[GET_IRON] - freq[DONE])) > 0.3
    for u, other in ((GET_IRON, DONE), (DONE, GET_IRON)):
        _assert_frequencies(labels[u], expected(u))
        for wrong_dist in (expected(other), dict.fromkeys(support, 1 / len(support))):
            with pytest.raises(AssertionError, match="frequency"):
                _assert_frequencies(labels[u], wrong_dist)


@pytest.mark.parametrize("wrong", [GET_IRON, USE_4], ids=["get_iron", "USE_4"])
def test_performance_teacher_answer_frequencies(wrong):
    proto, step = _freq_proto("performance")
    chain, a_star = _pork_chain()
    rho = np.full(T.N_TASKS, 0.3, np.float32)
    rho[[GET_COAL, MAKE_STONE_PICKAXE, GET_STONE, GET_IRON]] = [0.5, 0.1, 0.0, 0.9]
    r = rho[chain].astype(np.float64) + 0.01
    expected = dict(zip(chain, r / r.sum()))  # C is the chain; a* is no candidate when C is non-empty

    s = _state(proto, _broadcast(_pork_world(), B_FREQ)).replace(rho=jnp.asarray(rho))
    s1, _ = step(s, _full(wrong), _full(False, dtype=bool), jax.random.PRNGKey(21), VALUES)
    pend = jax.device_get(s1.conv.pending)
    assert np.all(pend.has_label)
    _assert_frequencies(pend.label, expected)
    assert a_star not in set(np.unique(pend.label).tolist())


def test_top_down_teacher_answers_the_most_abstract_valid_intention():
    proto, step = _freq_proto("top_down")
    chain, _ = _pork_chain()
    s = _state(proto, _broadcast(_pork_world(), B_FREQ))
    for i, wrong in enumerate([GET_IRON, USE_4, DONE, GET_WOOD]):
        s1, em = step(s, _full(wrong), _full(False, dtype=bool), jax.random.PRNGKey(30 + i), VALUES)
        np.testing.assert_array_equal(np.asarray(s1.conv.pending.label), chain[0])
        np.testing.assert_allclose(np.asarray(em.cost), 0.05, rtol=1e-6)


@pytest.mark.parametrize("teacher", TEACHERS)
def test_a_correct_decision_is_its_own_label(teacher):
    proto, step = _freq_proto(teacher)
    chain, a_star = _pork_chain()
    s = _state(proto, _broadcast(_pork_world(), B_FREQ))
    for i, right in enumerate(chain + [a_star]):
        s1, em = step(s, _full(right), _full(False, dtype=bool), jax.random.PRNGKey(40 + i), VALUES)
        np.testing.assert_array_equal(np.asarray(s1.conv.pending.label), right)
        np.testing.assert_allclose(np.asarray(em.cost), 0.01, rtol=1e-6)
        assert np.all(np.asarray(em.instructive) == 1)


@pytest.mark.parametrize("teacher", TEACHERS)
def test_every_teacher_answers_done_when_the_intention_is_satisfied(teacher):
    proto, step = _freq_proto(teacher)
    # get_wood pushed with no wood; the agent now holds one: satisfied
    s = _state(proto, _broadcast(_pork_world(inventory={"wood": 1}), B_FREQ), stack=[(BAKE_PORK, 0), (GET_WOOD, 0)])
    _, _, a_star, sat = O.valid_chain(_pork_world(inventory={"wood": 1}), GET_WOOD, 0)
    assert bool(sat)
    for i, wrong in enumerate([USE_4, GET_IRON, PRIM0 + int(a_star), GET_STONE]):
        s1, em = step(s, _full(wrong), _full(False, dtype=bool), jax.random.PRNGKey(50 + i), VALUES)
        np.testing.assert_array_equal(np.asarray(s1.conv.pending.label), DONE)
        np.testing.assert_allclose(np.asarray(em.cost), 0.05, rtol=1e-6)
    s1, em = step(s, _full(DONE), _full(False, dtype=bool), jax.random.PRNGKey(59), VALUES)
    np.testing.assert_array_equal(np.asarray(s1.conv.pending.label), DONE)
    np.testing.assert_allclose(np.asarray(em.cost), 0.01, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(s1.conv.depth), 1)


@pytest.mark.parametrize("teacher", TEACHERS)
def test_an_empty_chain_leaves_a_star_as_the_only_answer(teacher):
    """get_wood (no children) unsatisfied: C = {a*} for every teacher (the language teacher's
    'C plus a*' is still {a*})."""
    proto, step = _freq_proto(teacher)
    w = _pork_world()
    chain, length, a_star, sat = O.valid_chain(w, GET_WOOD, 0)
    assert int(length) == 0 and not bool(sat)
    s = _state(proto, _broadcast(w, B_FREQ), stack=[(BAKE_PORK, 0), (GET_WOOD, 0)])
    s1, _ = step(s, _full(GET_IRON), _full(False, dtype=bool), jax.random.PRNGKey(60), VALUES)
    np.testing.assert_array_equal(np.asarray(s1.conv.pending.label), PRIM0 + int(a_star))


def test_the_teachers_utterance_enters_the_known_set():
    proto, step = _freq_proto("top_down")
    known = _known_mask(["bake_pork"])
    s = _state(proto, _broadcast(_pork_world(), B_FREQ), known=known)
    assert not bool(proto.legal(s)[0, GET_COAL])
    s1, _ = step(s, _full(USE_4), _full(False, dtype=bool), jax.random.PRNGKey(80), VALUES)
    expect = np.asarray(known).copy()
    expect[GET_COAL] = True
    np.testing.assert_array_equal(np.asarray(s1.known), expect)
    assert bool(proto.legal(s1)[0, GET_COAL])


# --- 2. the performance teacher's rho ------------------------------------------------------------

def _rho_run(decisions, gates=None, rho0=None):
    """Run hand-chosen decisions [steps][3] on worlds (tree, tree, no tree); the other
    conversations of the batch only move UP (no pops).  Returns per step: (rho, requests, the
    first three conversations, their emissions)."""
    proto, step = _freq_proto("performance")
    n_rest = B_FREQ - 3
    worlds = _broadcast(_pork_world(), B_FREQ)
    tree = _tree_world()
    worlds = jax.tree.map(lambda x, t: jnp.asarray(np.concatenate([np.stack([t, t]), np.asarray(x)[2:]])), worlds, tree)
    s = _state(proto, worlds, rho=rho0)
    out = []
    for i, u in enumerate(decisions):
        g = list(gates[i]) if gates is not None else [False] * 3
        s, em = step(s, jnp.asarray(list(u) + [UP] * n_rest, jnp.int32), jnp.asarray(g + [False] * n_rest),
                     jax.random.PRNGKey(100 + i), VALUES)
        first3 = lambda x: x[:3]  # noqa: E731
        out.append((np.asarray(s.rho), int(s.requests), jax.device_get(jax.tree.map(first3, s.conv)),
                    jax.device_get(jax.tree.map(first3, em))))
    return out


def test_rho_one_satisfied_pop_moves_one_percent():
    run = _rho_run([[GET_WOOD, UP, UP], [PICKUP, UP, UP], [DONE, UP, UP]])
    expect = np.zeros(T.N_TASKS)
    np.testing.assert_allclose(run[1][0], expect, atol=1e-7)  # nothing popped yet
    expect[GET_WOOD] = 0.01
    np.testing.assert_allclose(run[2][0], expect, atol=1e-7)
    conv = run[2][2]
    np.testing.assert_array_equal(conv.depth, [1, 1, 1])
    assert conv.world.inventory[0, R.ITEM_ID["wood"]] == 1


def test_rho_two_simultaneous_satisfied_pops_fold_like_two_sequential_ones():
    simultaneous = _rho_run([[GET_WOOD, GET_WOOD, UP], [PICKUP, PICKUP, UP], [DONE, DONE, UP]])
    sequential = _rho_run([[GET_WOOD, GET_WOOD, UP], [PICKUP, PICKUP, UP], [DONE, UP, UP], [UP, DONE, UP]])
    assert simultaneous[-1][0][GET_WOOD] == pytest.approx(1 - 0.99 ** 2, abs=1e-7)  # 0.0199
    assert sequential[-2][0][GET_WOOD] == pytest.approx(0.01, abs=1e-7)
    assert sequential[-1][0][GET_WOOD] == pytest.approx(0.99 * 0.01 + 0.01, abs=1e-7)
    others = np.delete(simultaneous[-1][0], GET_WOOD)
    np.testing.assert_array_equal(others, 0.0)


def test_rho_unsatisfied_pop_decays_and_mixed_pops_average():
    rho0 = np.zeros(T.N_TASKS, np.float32)
    rho0[GET_WOOD] = 0.5
    # world 2 has no tree: its get_wood is popped unsatisfied
    run = _rho_run([[UP, UP, GET_WOOD], [UP, UP, PICKUP], [UP, UP, DONE]], rho0=rho0)
    assert run[-1][0][GET_WOOD] == pytest.approx(0.5 * 0.99, abs=1e-7)
    # one satisfied and one unsatisfied pop in the same micro-step, from 0: the documented
    # folding moves rho by 1 - 0.99^2 toward their mean 1/2
    run = _rho_run([[GET_WOOD, UP, GET_WOOD], [PICKUP, UP, PICKUP], [DONE, UP, DONE]])
    assert run[-1][0][GET_WOOD] == pytest.approx((1 - 0.99 ** 2) * 0.5, abs=1e-7)


def test_rho_counts_pops_inside_an_execution():
    # world 0: push get_wood, [do] it, PICKUP silently, [done] silently: the execution pops it
    gates = [[False] * 3, [True, False, False], [False] * 3, [False] * 3, [False] * 3]
    run = _rho_run([[GET_WOOD, UP, UP], [DO, UP, UP], [PICKUP, UP, UP], [DONE, UP, UP], [UP, UP, UP]], gates=gates)
    rho, _, conv, _ = run[1]
    assert conv.executing.tolist() == [True, False, False] and conv.exec_id[0] == 0
    em2, em3 = run[2][3], run[3][3]
    assert em2.instructive.tolist() == [0, 1, 1] and em3.instructive.tolist() == [0, 1, 1]
    assert em2.exec.valid.tolist() == [True, False, False] and em2.exec.exec_id[0] == 0
    assert em2.exec.decision[0] == PICKUP and em2.exec.intention[0] == GET_WOOD
    out = em3.outcome
    assert out.valid.tolist() == [True, False, False] and out.score[0] == 1.0 and out.exec_id[0] == 0
    assert out.intention[0] == GET_WOOD
    assert em3.evaluative.tolist() == [1, 0, 0]
    assert em3.cost[0] == pytest.approx(0.2)
    rho, _, conv, _ = run[3]
    assert rho[GET_WOOD] == pytest.approx(0.01, abs=1e-7)
    assert conv.executing.tolist() == [False] * 3 and conv.depth.tolist() == [1, 1, 1]
    # the [do] transition spans the execution: emitted at the next talking step, reward -0.2
    tr = run[4][3].transition
    assert tr.valid[0] and tr.decision[0] == DO and not tr.has_label[0] and not tr.terminal[0]
    assert tr.reward[0] == pytest.approx(-0.2) and tr.intention[0] == GET_WOOD and tr.next_intention[0] == BAKE_PORK
    assert tr.obs.agent[0].tolist() == [1, 1] and tr.next_obs.inventory[0][R.ITEM_ID["wood"]] == 1
    assert tr.legal[0, DO] and not tr.next_legal[0, DO]  # the gate opened at [do] only
    # instructive: one per talking conversation and step ([do] excluded); evaluative: one at step 4
    mine = sum(int((e.instructive + e.evaluative).sum()) for _, _, _, e in run)
    assert mine == 3 + 2 + 2 + (2 + 1) + 3
    assert run[-1][1] == mine + 5 * (B_FREQ - 3)


def test_rho_counts_every_instance_unwound_at_the_execution_cap():
    rho0 = np.zeros(T.N_TASKS, np.float32)
    rho0[[GET_WOOD, GET_STONE]] = 0.5
    # world 0: push get_wood, [do], push get_stone silently, two moves: exec_cap=2 unwinds both
    gates = [[False] * 3, [True, False, False], [False] * 3, [False] * 3, [False] * 3]
    run = _rho_run([[GET_WOOD, UP, UP], [DO, UP, UP], [GET_STONE, UP, UP], [UP, UP, UP], [UP, UP, UP]],
                   gates=gates, rho0=rho0)
    assert run[2][2].depth[0] == 3 and run[3][2].executing[0]
    assert not run[3][3].outcome.valid[0]
    np.testing.assert_allclose(run[3][0][[GET_WOOD, GET_STONE]], [0.5, 0.5], atol=1e-7)
    out = run[4][3].outcome
    assert out.valid.tolist() == [True, False, False] and out.score[0] == 0.0 and out.intention[0] == GET_WOOD
    rho, _, conv, _ = run[4]
    assert conv.depth.tolist() == [1, 1, 1] and not conv.executing[0]
    np.testing.assert_allclose(rho[[GET_WOOD, GET_STONE]], [0.495, 0.495], atol=1e-7)
    assert conv.world.steps.tolist() == [2, 5, 5]
