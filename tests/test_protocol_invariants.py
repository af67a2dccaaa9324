"""The interaction protocol (SPEC 4-6) against independent expectations.

1. the teachers' answers: top_down is deterministic, the pragmatic teachers' empirical answer
   frequencies over thousands of identical conversations match distributions computed here in
   NumPy from the SPEC 5 formulas, and a satisfied intention is always answered with [done];
2. the performance teacher's rho: hand-computed exponential averages over popped instances,
   talking and executing, including the documented folding of simultaneous pops;
3. a random legal policy never breaks the protocol's bookkeeping invariants, for every algorithm;
4. silent execution (an oracle executor under ceil) costs exactly one evaluative request per episode;
5. micro_step and rollout compile once (chex.assert_max_traces);
and a regression test for a bug once found in the test-time evaluator (an illegal decision must be
a no-op).  Bad configurations are refused in tests/test_config.py.

Worlds are hand-built where the expected answer depends on the map, so these tests do not depend
on the layout generator.
"""
from __future__ import annotations

import functools
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import evaluation as EV
from ceil_jax import oracle as O
from ceil_jax import policies as POL
from ceil_jax import protocol as P
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax import world as W
from ceil_jax.config import TEACHERS, Config, Values

N = T.index
PRIM0, DO, DONE, ND = P.PRIM0, P.DO, P.DONE, P.N_DECISIONS
UP, PICKUP, USE_4 = PRIM0 + R.UP, PRIM0 + R.PICKUP, PRIM0 + R.ACTION_ID["USE_4"]
GET_WOOD, GET_STONE, GET_COAL = N("get_wood"), N("get_stone"), N("get_coal")
MAKE_STONE_PICKAXE = N("make_stone_pickaxe")
GET_IRON, BAKE_PORK = N("get_iron"), N("bake_pork")

B_FREQ = 4000  # conversations per frequency test
Z = 4.5  # tolerance of a frequency, in standard errors


from hand_built import PORK_OBJECTS  # noqa: E402,F401
from hand_built import broadcast as _broadcast, fresh_state as _fresh_state, known_mask as _known_mask  # noqa: E402
from hand_built import pork_world as _pork_world, stack as _stack, state as _state, tree_world as _tree_world  # noqa: E402
from hand_built import world as _world  # noqa: E402,F401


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


VALUES = Values.make()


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


# --- 3. a random legal policy never breaks an invariant ------------------------------------------

CHUNK = 600
CHUNK_VALUES = (Values.make(), Values.make(cost_correct=0.02, cost_wrong=0.07, cost_evaluate=0.3))


def _mixed(expert, p_expert):
    """The random legal policy, replaced by ``expert`` with probability ``p_expert`` where the
    expert's decision is legal (so episodes also succeed)."""
    rnd = POL.random_policy()

    def policy(params, key, conv, legal):
        k_r, k_e, k_mix = jax.random.split(key, 3)
        u, gate = rnd(params, k_r, conv, legal)
        u_e, _ = expert(params, k_e, conv, legal)
        ok = jnp.take_along_axis(legal, u_e[:, None], 1)[:, 0] & (u_e != DO)
        use = ok & (jax.random.uniform(k_mix, u.shape) < p_expert)
        return jnp.where(use, u_e, u), gate

    return policy


def _driver(proto, policy):
    """A jitted chunk of CHUNK micro-steps (rollout's loop, plus what each step saw and did)."""

    def step(s, key, values):
        k_pol, k_step = jax.random.split(key)
        pre = proto.legal(s)
        u, gate = policy(None, k_pol, s.conv, pre)
        c = s.conv
        top = jnp.take_along_axis(c.stack_task, (c.depth - 1)[:, None], 1)[:, 0]
        base = jnp.take_along_axis(c.stack_base, (c.depth - 1)[:, None], 1)[:, 0]
        chain, length, a_star, sat = jax.vmap(O.valid_chain)(c.world, top, base)  # the oracle's view
        seen = dict(u=u, gate=gate, legal=pre & ((jnp.arange(ND) != DO)[None, :] | gate[:, None]), top=top,
                    executing=c.executing, depth=c.depth, exec_depth=c.exec_depth, agent=c.world.agent, inventory=c.world.inventory,
                    chain=chain, length=length, a_star=a_star, sat=sat)
        s2, em = proto.micro_step(s, u, gate, k_step, values)
        c2 = s2.conv
        after = dict(depth=c2.depth, steps=c2.world.steps, decisions=c2.decisions, conv_requests=c2.requests,
                     requests=s2.requests, episodes=s2.episodes, known=s2.known, rho=s2.rho,
                     next_exec_id=s2.next_exec_id)
        return s2, (em, seen, after)

    def chunk(s, key, values):
        return jax.lax.scan(lambda c, k: step(c, k, values), s, jax.random.split(key, CHUNK))

    return jax.jit(chex.assert_max_traces(chunk, n=1))


# bank_size = n_worlds: one compiled layout bank for every case (the bank wraps; layouts repeat)
_W = dict(n_worlds=128, bank_size=128)
RANDOM_CASES = {  # (config, policy, whether some episodes must succeed)
    # ceil keeps the rules of before SPEC 7b (rho from every pop, levels by stack depth); the
    # others the default ones (rho from executions, levels by tree distance)
    "ceil": (Config(algo="ceil", teacher="language", beta=0.0, episode_cap=60, exec_cap=15, rho_rule="pops",
                    level_rule="depth", **_W), POL.random_policy(), False),
    "ahil": (Config(algo="ahil", teacher="performance", beta=1.0, episode_cap=60, **_W),
             _mixed(POL.oracle_talker(), 0.5), False),
    "hil": (Config(algo="hil", teacher="top_down", beta=0.0, **_W), POL.random_policy(), False),  # default caps
    "fil": (Config(algo="fil", teacher="language", beta=1.0, episode_cap=100, **_W),
            _mixed(POL.oracle_talker(teacher_tasks=False), 0.5), True),
    "frl": (Config(algo="frl", teacher="top_down", beta=0.0, **_W), _mixed(POL.oracle_executor(), 0.9), True),
}


def _cat(trees):
    return jax.tree.map(lambda *x: np.concatenate(x, 0), *trees)


@pytest.mark.parametrize("name", list(RANDOM_CASES))
def test_random_legal_policy_keeps_every_invariant(name):
    cfg, policy, must_succeed = RANDOM_CASES[name]
    proto = P.make(cfg)
    algo = proto.algo
    chex.clear_trace_counter()
    run = _driver(proto, policy)
    s = _fresh_state(proto, jax.random.PRNGKey(7))
    outs, cost_vals = [], []
    for i, values in enumerate(CHUNK_VALUES):  # new key, state and Values: no retrace
        s, out = run(s, jax.random.PRNGKey(1000 + i), values)
        outs.append(jax.device_get(out))
        cost_vals.append(np.broadcast_to(np.array([float(values.cost_correct), float(values.cost_wrong),
                                                   float(values.cost_evaluate)]), (CHUNK, 3)))
    final = jax.device_get(s)
    em, seen, after = _cat(outs)
    cv = np.concatenate(cost_vals, 0)  # [L, 3] the Values of each step
    L, B = seen["u"].shape
    t_idx = np.arange(L)[:, None]
    u, legal, exe = seen["u"], seen["legal"], seen["executing"]
    assert np.all(legal[np.arange(L)[:, None], np.arange(B)[None, :], u]), "the policy chose an illegal decision"
    talking = ~exe
    silent = algo.silent
    hier = not silent

    # -- request totals
    per_step = em.instructive + em.evaluative + em.rewards  # [L, B]
    assert np.all(np.isin(em.instructive, [0, 1])) and np.all(np.isin(em.evaluative, [0, 1]))
    assert np.all(np.isin(em.rewards, [0, 1]))
    np.testing.assert_array_equal(after["requests"], np.cumsum(per_step.sum(1)))
    assert np.all(np.diff(after["requests"]) >= 0)
    assert final.requests == after["requests"][-1]
    np.testing.assert_array_equal(after["episodes"], np.cumsum(em.episode.valid.sum(1)))
    if silent:
        assert np.all(em.instructive == 0) and np.all(em.evaluative == 0)
        np.testing.assert_array_equal(em.rewards, (u >= PRIM0) & (u < DO))
        assert np.all(em.rewards == 1)  # frl: every decision is a primitive with one reward request
    else:
        assert np.all(em.rewards == 0)
        np.testing.assert_array_equal(em.instructive, talking & (u != DO))
        np.testing.assert_array_equal(em.evaluative, em.outcome.valid)

    # -- per-step cost: instructive cost (correct or wrong) + evaluative cost
    instr_cost = em.cost - em.evaluative * cv[:, 2:3]
    is_c = np.isclose(instr_cost, cv[:, 0:1], atol=1e-6)
    is_w = np.isclose(instr_cost, cv[:, 1:2], atol=1e-6)
    assert np.all(np.where(em.instructive == 1, is_c | is_w, np.isclose(instr_cost, 0.0, atol=1e-6)))
    assert np.all(np.isfinite(em.cost))

    # -- the stack and the caps (after each step, ended episodes restarted)
    assert after["depth"].min() >= 1 and after["depth"].max() <= P.DEPTH
    assert after["steps"].max() <= proto.episode_cap and after["decisions"].max() <= proto.decision_cap
    if algo.talk[: T.N_TASKS].any():
        assert after["depth"].max() == P.DEPTH, "the random walk never filled the stack (weak test)"
    ep = em.episode
    assert ep.valid.any(), "no episode ended (weak test)"
    assert np.all(ep.steps[ep.valid] <= proto.episode_cap) and np.all(ep.steps[ep.valid] >= 0)
    assert np.all(np.isfinite(ep.cost[ep.valid])) and np.all(ep.cost[ep.valid] >= 0)
    np.testing.assert_array_equal(after["decisions"][ep.valid], 0)
    np.testing.assert_array_equal(after["steps"][ep.valid], 0)
    np.testing.assert_array_equal(after["depth"][ep.valid], 1)
    np.testing.assert_array_equal(after["conv_requests"][ep.valid], 0)

    # -- per-episode accounting from the per-step counts
    is_prim = (u >= PRIM0) & (u < DO)
    n_checked = 0
    for b in range(B):
        ends = np.flatnonzero(ep.valid[:, b])
        starts = np.concatenate([[0], ends[:-1] + 1])
        for a, e in zip(starts, ends):
            seg = slice(a, e + 1)
            assert e + 1 - a <= proto.decision_cap  # one decision per micro-step
            assert ep.requests[e, b] == per_step[seg, b].sum()
            assert ep.cost[e, b] == pytest.approx(em.cost[seg, b].sum(), abs=1e-4)
            ne = em.evaluative[seg, b].sum()
            c_eval = (cv[seg, 2] * em.evaluative[seg, b]).sum()
            cmin = (np.minimum(cv[seg, 0], cv[seg, 1]) * em.instructive[seg, b]).sum() + c_eval
            cmax = (np.maximum(cv[seg, 0], cv[seg, 1]) * em.instructive[seg, b]).sum() + c_eval
            assert cmin - 1e-4 <= ep.cost[e, b] <= cmax + 1e-4
            assert ne == em.outcome.valid[seg, b].sum()
            if cfg.beta == 0.0:
                assert ep.steps[e, b] == is_prim[seg, b].sum()
            if silent:
                assert ep.requests[e, b] == ep.steps[e, b] and ep.cost[e, b] == 0.0
            # running conversation counters within the episode
            np.testing.assert_array_equal(after["conv_requests"][a:e, b], np.cumsum(per_step[a:e, b]))
            n_checked += 1
        if len(ends) == 0 or ends[-1] < L - 1:
            a = 0 if len(ends) == 0 else ends[-1] + 1
            np.testing.assert_array_equal(after["conv_requests"][a:, b], np.cumsum(per_step[a:, b]))
            np.testing.assert_array_equal(after["decisions"][a:, b], np.arange(1, L - a + 1))
    assert n_checked == ep.valid.sum()
    if must_succeed:
        assert ep.success[ep.valid].any(), "no episode succeeded (weak test)"

    # -- transitions: one per talking decision, emitted at the next talking state
    tr = em.transition
    v = tr.valid
    assert not v[0].any()
    makes = (talking | silent) & np.ones_like(u, bool)  # every decision of the random policy is legal
    last = np.maximum.accumulate(np.where(makes, t_idx, -1), axis=0)
    maker = np.concatenate([np.full((1, B), -1), last[:-1]], 0)  # the last pending-maker before t
    tt, bb = np.nonzero(v)
    m = maker[tt, bb]
    assert np.all(m >= 0)
    np.testing.assert_array_equal(tr.decision[tt, bb], u[m, bb])
    np.testing.assert_array_equal(tr.intention[tt, bb], seen["top"][m, bb])
    np.testing.assert_array_equal(tr.legal[tt, bb], legal[m, bb])
    np.testing.assert_array_equal(tr.obs.agent[tt, bb], seen["agent"][m, bb])
    np.testing.assert_array_equal(tr.obs.inventory[tt, bb], seen["inventory"][m, bb])
    np.testing.assert_array_equal(tr.next_legal[tt, bb], legal[tt, bb])  # [do] where the gate opened
    np.testing.assert_array_equal(tr.next_intention[tt, bb], seen["top"][tt, bb])
    np.testing.assert_array_equal(tr.next_obs.agent[tt, bb], seen["agent"][tt, bb])
    assert np.all(tr.legal[tt, bb, tr.decision[tt, bb]]), "a transition's decision is outside its legal mask"
    if not algo.gated:
        assert not tr.legal[..., DO][v].any() and not tr.next_legal[..., DO][v].any()
    assert np.all(~exe[tt, bb] | silent)  # resolved at a talking state
    if hier:
        assert np.all(~exe[m, bb])
    ep_cum = np.cumsum(ep.valid, 0)
    ended_between = ep_cum[tt - 1, bb] - np.where(m > 0, ep_cum[np.maximum(m - 1, 0), bb], 0) > 0
    np.testing.assert_array_equal(tr.terminal[tt, bb], ended_between)
    assert np.all(np.isfinite(tr.reward[v]))
    d_, r_, lab, hl = tr.decision[tt, bb], tr.reward[tt, bb], tr.label[tt, bb], tr.has_label[tt, bb]
    cvm = cv[m]
    if silent:
        assert not hl.any() and np.all(np.isin(r_, [0.0, 1.0]))
        assert np.all(tr.terminal[tt, bb][r_ == 1.0])
        # one +1 per succeeded episode (the last ones may still be pending)
        pend = final.conv.pending
        still = (pend.valid & pend.terminal & (pend.reward == 1.0)).sum()
        assert (r_ == 1.0).sum() + still == ep.success[ep.valid].sum()
    else:
        np.testing.assert_array_equal(hl, d_ != DO)
        np.testing.assert_allclose(r_[d_ == DO], -cvm[d_ == DO, 2], rtol=1e-6)
        right = hl & (lab == d_)
        np.testing.assert_allclose(r_[right], -cvm[right, 0], rtol=1e-6)
        np.testing.assert_allclose(r_[hl & ~right], -cvm[hl & ~right, 1], rtol=1e-6)
        assert np.all((lab[hl] >= 0) & (lab[hl] < ND) & (lab[hl] != DO))
        if not algo.teacher_tasks:
            assert np.all(lab[hl] >= PRIM0)
        # the teacher against the oracle at the decision's state (SPEC 4 step 3, SPEC 5)
        ch, ln, ap, sat = seen["chain"][m, bb], seen["length"][m, bb], PRIM0 + seen["a_star"][m, bb], seen["sat"][m, bb]
        in_chain = np.any(ch == d_[:, None], axis=1)
        correct = np.where(sat, d_ == DONE, in_chain | (d_ == ap))
        np.testing.assert_array_equal((lab == d_)[hl], correct[hl])
        wrong = hl & ~correct
        depth_at = np.concatenate([np.ones((1, B), int), after["depth"][:-1]], 0)[m, bb]
        # tasks are candidates only where the learner could push them (not on a full stack)
        use_chain = algo.teacher_tasks & (ln > 0) & (depth_at < P.DEPTH)
        in_c = np.where(use_chain, np.any(ch == lab[:, None], axis=1), lab == ap)
        if cfg.teacher == "top_down":
            expect = np.where(sat, DONE, np.where(use_chain, ch[:, 0], ap))
            np.testing.assert_array_equal(lab[wrong], expect[wrong])
        elif cfg.teacher == "performance":
            assert np.all(np.where(sat, lab == DONE, in_c)[wrong])
        else:  # language: C plus a*
            assert np.all(np.where(sat, lab == DONE, in_c | (lab == ap))[wrong])
        assert wrong.any() and (hl & correct).any(), "weak test: no wrong or no correct decisions"
        # what was applied: the learner's decision, or with beta=1.0 the answer to a wrong one
        applied = np.where(wrong & (cfg.beta == 1.0), lab, d_)
        depth_before = np.concatenate([np.ones((1, B), int), after["depth"][:-1]], 0)[m, bb]
        steps_before = np.concatenate([np.zeros((1, B), int), after["steps"][:-1]], 0)[m, bb]
        go_on = hl & ~ep.valid[m, bb]
        pushed = go_on & (applied < T.N_TASKS) & (depth_before < P.DEPTH)
        np.testing.assert_array_equal(seen["top"][tt, bb][pushed], applied[pushed])
        np.testing.assert_array_equal(after["depth"][m, bb][pushed], depth_before[pushed] + 1)
        stepped = go_on & (applied >= PRIM0) & (applied < DO)
        np.testing.assert_array_equal(after["steps"][m, bb][stepped], steps_before[stepped] + 1)
        popped = go_on & (applied == DONE)
        np.testing.assert_array_equal(after["depth"][m, bb][popped], depth_before[popped] - 1)
    # every decision that made a pending transition is emitted once, unless still pending
    pend = final.conv.pending
    np.testing.assert_array_equal(v.sum(0), makes.sum(0) - pend.valid)
    np.testing.assert_array_equal(tr.terminal.sum(0) + (pend.valid & pend.terminal), ep.valid.sum(0))

    # -- execution records, ids and outcomes
    ex, out = em.exec, em.outcome
    if silent:
        assert not ex.valid.any() and not out.valid.any()
    else:
        np.testing.assert_array_equal(ex.valid, exe)
        et, eb = np.nonzero(ex.valid)
        np.testing.assert_array_equal(ex.decision[et, eb], u[et, eb])
        np.testing.assert_array_equal(ex.legal[et, eb], legal[et, eb])
        assert np.all(ex.legal[et, eb, ex.decision[et, eb]]) and not np.any(ex.decision[et, eb] == DO)
        assert not ex.legal[..., DO][ex.valid].any()
        np.testing.assert_array_equal(ex.obs.agent[et, eb], seen["agent"][et, eb])
        starts = talking & (u == DO)
        if algo.gated:
            assert starts.any(), "no execution started (weak test)"
            assert out.valid.any()
        else:
            assert not starts.any()
        # ids are handed out in (step, world) order
        st_t, st_b = np.nonzero(starts)
        ids = np.full((L, B), -1)
        ids[st_t, st_b] = np.arange(len(st_t))
        assert final.next_exec_id == len(st_t)
        np.testing.assert_array_equal(after["next_exec_id"], np.cumsum(starts.sum(1)))
        latest = np.maximum.accumulate(ids, axis=0)  # the id of each world's latest execution
        np.testing.assert_array_equal(ex.exec_id[et, eb], latest[et, eb])
        ot, ob = np.nonzero(out.valid)
        np.testing.assert_array_equal(out.exec_id[ot, ob], latest[ot, ob])
        assert len(np.unique(out.exec_id[ot, ob])) == len(ot), "an execution ended twice"
        assert np.all(np.isin(out.score[ot, ob], [0.0, 1.0]))
        # every started execution ended, or is still running
        assert len(ot) + final.conv.executing.sum() == len(st_t)
        start_step = np.maximum.accumulate(np.where(starts, t_idx, -1), axis=0)[ot, ob]
        np.testing.assert_array_equal(out.intention[ot, ob], seen["top"][start_step, ob])
        np.testing.assert_array_equal(out.obs.agent[ot, ob], seen["agent"][start_step, ob])
        # an exec record of an execution comes before its outcome, in the same world
        out_step = np.full(len(st_t), L)
        out_step[out.exec_id[ot, ob]] = ot
        assert np.all(et <= out_step[ex.exec_id[et, eb]])
        np.testing.assert_array_equal(st_b[ex.exec_id[et, eb]], eb)

    # -- utterance levels, the known set and rho
    lv = em.levels
    assert np.all(np.isin(lv, [0, 1]))
    if silent:
        assert not lv.any()
    else:
        if cfg.level_rule == "depth":  # [do] acts at its depth index d-1, a push lands on index d
            at = np.where(u == DO, seen["depth"] - 1, np.where(u < T.N_TASKS, seen["depth"], 3))
            level = 3 - np.minimum(at, 3)
        else:  # SPEC 7b: the uttered task's level in the bake_pork tree, written out by hand
            by_hand = np.zeros(T.N_TASKS, int)
            by_hand[[BAKE_PORK, GET_COAL, N("hit_pig"), MAKE_STONE_PICKAXE, N("make_arrow"), N("make_bow")]] = \
                [3, 2, 2, 1, 1, 1]
            level = np.where(u == DO, by_hand[seen["top"]], np.where(u < T.N_TASKS, by_hand[np.minimum(u, 18)], 0))
        expect = np.zeros((L, B, 4), bool)
        expect[np.arange(L)[:, None], np.arange(B)[None, :], level] = True
        expect &= (talking & (u != DONE))[..., None]
        np.testing.assert_array_equal(lv.astype(bool), expect)
        if not algo.gated and cfg.level_rule == "depth":
            assert not lv[..., 3].any()  # never level IV without [do]
        if not algo.gated and cfg.level_rule == "tree":  # IV without [do]: a push of the main task
            np.testing.assert_array_equal(lv[..., 3].astype(bool), talking & (u == BAKE_PORK))
    assert np.all(np.diff(after["known"].astype(int), axis=0) >= 0)
    assert np.all(np.isfinite(after["rho"])) and after["rho"].min() >= 0 and after["rho"].max() <= 1
    if hier and cfg.rho_rule == "pops":
        assert after["rho"][-1].max() > 0  # something was popped
    elif cfg.rho_rule == "executions":
        # rho replayed from the outcomes: each ended execution of task k moves rho_k toward its
        # score, a cap that cut it (it did not end with the [done] of its own instance) a failure
        out = em.outcome
        own_done = (u == DONE) & (seen["depth"] == seen["exec_depth"])
        won = (out.score > 0) & own_done
        ref = np.zeros(T.N_TASKS)
        for t in range(L):
            for k in range(T.N_TASKS):
                ended = out.valid[t] & (out.intention[t] == k)
                n = ended.sum()
                if n:
                    keep = 0.99 ** n
                    ref[k] = keep * ref[k] + (1 - keep) * (won[t] & ended).sum() / n
            np.testing.assert_allclose(after["rho"][t], ref, atol=1e-5)
        if algo.gated:
            assert out.valid.any() and (won & out.valid).any(), "no execution ended, or none won (weak test)"
        else:  # a learner that never executes keeps rho = 0 (its performance teacher is uniform)
            assert not out.valid.any()
            np.testing.assert_array_equal(after["rho"], 0.0)



# --- 4. silent execution: one evaluative request per episode --------------------------------------

EXEC_LEN = 160


def test_oracle_executor_costs_one_evaluative_request_per_episode():
    """ceil with an oracle executor: [do] at the root, then the expert silently.  Every episode
    succeeds with exactly one request, the evaluative one, priced by the Values of its chunk."""
    proto = P.make(Config(algo="ceil", teacher="top_down", **_W))
    chex.clear_trace_counter()
    pol = POL.oracle_executor()
    roll = jax.jit(chex.assert_max_traces(lambda s, k, v: P.rollout(proto, pol, None, s, k, v, EXEC_LEN), n=1))
    refresh = jax.jit(proto.refresh_bank)
    s = _fresh_state(proto, jax.random.PRNGKey(3))
    total_outcomes = total_episodes = 0
    for i, c_eval in enumerate([0.2, 0.5, 0.125]):
        values = Values.make(cost_evaluate=c_eval)
        if i:
            s = refresh(s, jax.random.PRNGKey(300 + i))  # a new state (fresh layouts): no retrace
        before = int(s.requests)
        s, em = roll(s, jax.random.PRNGKey(200 + i), values)
        em = jax.device_get(em)
        assert not em.instructive.any(), "a silent execution asked an instructive request"
        assert not em.rewards.any()
        np.testing.assert_array_equal(em.evaluative, em.outcome.valid)
        ep = em.episode
        assert ep.valid.sum() >= 128
        np.testing.assert_array_equal(ep.requests[ep.valid], 1)
        assert np.all(ep.success[ep.valid])
        np.testing.assert_allclose(ep.cost[ep.valid], c_eval, rtol=1e-6)
        assert np.all(ep.steps[ep.valid] <= proto.episode_cap) and np.all(ep.steps[ep.valid] > 0)
        out = em.outcome
        assert np.all(out.score[out.valid] == 1.0) and np.all(out.intention[out.valid] == BAKE_PORK)
        # each outcome ends its episode in the same micro-step (the root is popped)
        np.testing.assert_array_equal(out.valid, ep.valid)
        assert int(s.requests) - before == out.valid.sum()
        # the only talking decision is [do] at the root: level IV, transitions are [do] spans
        np.testing.assert_array_equal(em.levels[..., :3], 0)
        tr = em.transition
        assert np.all(tr.decision[tr.valid] == DO) and np.all(tr.terminal[tr.valid]) and not tr.has_label.any()
        # a [do] transition is priced when the [do] is taken: the one in flight in each world at
        # the chunk's start carries the previous chunk's Values
        r = tr.reward[tr.valid]
        prev = [0.2, 0.5, 0.125][i - 1] if i else c_eval
        assert np.all(np.isclose(r, -c_eval) | np.isclose(r, -prev))
        if i:
            assert np.isclose(r, -prev).sum() == 128
        assert np.all(em.exec.decision[em.exec.valid] != DO)
        total_outcomes += int(out.valid.sum())
        total_episodes += int(ep.valid.sum())
    assert int(s.requests) == total_outcomes == total_episodes == int(s.episodes)


# --- 5. no retracing ------------------------------------------------------------------------------

RETRACE_CFG = Config(algo="ceil", teacher="performance", n_worlds=3, bank_size=2)


def test_micro_step_does_not_retrace():
    proto = P.make(RETRACE_CFG)
    chex.clear_trace_counter()
    step = jax.jit(chex.assert_max_traces(proto.micro_step, n=1))
    n = RETRACE_CFG.n_worlds
    s = _state(proto, _stack([_tree_world(), _pork_world(), _tree_world()]))
    for i in range(6):
        values = Values.make(cost_correct=0.01 * (i + 1), cost_evaluate=0.1 + i)
        u = jnp.asarray(np.random.default_rng(i).integers(0, ND, n), jnp.int32)
        s, _ = step(s, u, jnp.asarray([i % 2 == 0] * n), jax.random.PRNGKey(i), values)
        if i == 2:  # a new hand-built state of the same shapes is the same program
            s = _state(proto, _stack([_pork_world()] * n), rho=np.full(T.N_TASKS, 0.5),
                       stack=[(BAKE_PORK, 0), (GET_WOOD, 0)])
    # and the guard does catch a changed signature
    with pytest.raises(AssertionError, match="traced > 1"):
        step(s, jnp.zeros(n, jnp.int16), jnp.zeros(n, bool), jax.random.PRNGKey(6), VALUES)


# --- regression: a bug found while writing these tests --------------------------------------------------------

def test_evaluator_treats_an_illegal_decision_as_a_no_op():
    """Regression (protocol.make_evaluator, ``one``): an illegal decision is replaced by -1 and
    must be a no-op; ``is_task = u < T.N_TASKS`` once held for -1 and pushed a bogus intention.

    Reproduction: the oracle executor that first utters [do] (illegal inside an execution) must
    still solve every layout, since that decision is a no-op; with the bug most layouts fail."""
    proto = P.make(Config(n_worlds=8, bank_size=8))
    executor = POL.oracle_executor()

    def illegal_first(params, key, conv, legal):
        u, gate = executor(params, key, conv, legal)
        return jnp.where(conv.decisions == 0, DO, u).astype(jnp.int32), gate

    # (the expert alone solves 100% of layouts: test_oracle.py and the oracle-executor test above)
    rate, success, steps, _, _ = EV.make_evaluator(proto, illegal_first, 8)(None, _known_mask(Config().known_tasks),
                                                                     EV.eval_keys(0, 8), jax.random.PRNGKey(0))
    assert rate == 1.0, f"one illegal decision derailed the evaluation: success {success}, steps {steps}"
