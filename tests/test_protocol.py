"""The protocol (SPEC 4-5) on scripted policies: hand-counted requests and costs on a hand-built
corridor layout, the paper's example, who is followed (beta), the full-stack refusal and evaluation.
The teachers' answers one decision at a time are in test_teachers.py."""
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import Config
from ceil_jax import evaluation as EV
from ceil_jax import oracle as O
from ceil_jax import scripted as Pol
from ceil_jax import protocol as P
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax import world as W
from hand_built import fresh_state as _fresh_state, known_mask as _known

N = T.index
VALUES = Config(preset="paper").values()
DO, BAKE_PORK = P.DO, N("bake_pork")

# A snake corridor of 12 cells; everything else in the interior is rock.
PATH = [(1, c) for c in range(1, 9)] + [(2, 8), (3, 8), (3, 7), (3, 6)]
CORRIDOR = ["", "stone", "tree", "lumbershop", "workspace", "coal", "tree", "stone", "tree", "grass", "pig", "furnace"]


def corridor_world(task="bake_pork", agent_index=0):
    cells = np.full((10, 10), R.BLOCK, np.uint8)
    for (r, c), name in zip(PATH, CORRIDOR):
        cells[r, c] = R.OBJECT_ID[name] if name else R.EMPTY
    return W.WorldState(cells=jnp.asarray(cells), agent=jnp.asarray(PATH[agent_index], jnp.int32),
                        inventory=jnp.zeros(R.N_ITEMS, jnp.uint8), task=jnp.int32(N(task)), steps=jnp.int32(0))


# Walking bake_pork's tree by hand on the corridor (agent at index 0), the expert acts at:
# stone@1 (1 move), tree@2 (1), lumbershop@3 (1), workspace@4 (1), coal@5 (1), tree@6 (1),
# stone@7 (1), lumbershop@3 (4), tree@8 (5), grass@9 (1), lumbershop@3 (6), pig@10 (7),
# furnace@11 (1): 31 moves + 13 own-step actions = 44 primitives.  The top-down talker also pushes
# get_coal, make_stone_pickaxe, get_stone, make_stick, get_wood, hit_pig, make_arrow, get_wood,
# get_stone, make_bow, get_wood, get_string (12) and says [done] 13 times: 69 decisions.
HAND = {"primitives": 44, "talker_decisions": 69}


def _batch(tree, n):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), tree)


def start_on(proto, world, n=2, key=0):
    """A ProtocolState whose conversations all start on ``world``."""
    s = proto.init(jax.random.PRNGKey(key))
    return s.replace(conv=jax.vmap(proto.new_conversation)(_batch(world, n)))


@functools.lru_cache(maxsize=None)
def _proto(config):
    return P.make(config)


def proto_for(**kw):
    """The protocol of Config(**kw); beta defaults to 0 here (Algorithm 1: the learner's own
    decisions are applied) and own_episodes to 0 (the default recipe's own episodes, chosen by
    the start layout's hash, would execute some), so the hand-counted scenarios do not depend on
    the preset."""
    return _proto(Config(**({"beta": 0.0, "own_episodes": 0.0} | kw)))


POLICIES = {"talker": Pol.oracle_talker(), "flat_talker": Pol.oracle_talker(teacher_tasks=False),
            "executor": Pol.oracle_executor(), "random": Pol.random_policy()}


@functools.lru_cache(maxsize=None)
def _roll(config, policy):
    return jax.jit(functools.partial(P.rollout, _proto(config), POLICIES[policy], None), static_argnums=(3,))


def run(proto, policy, state, steps, key=1):
    """``steps`` micro-steps of the named scripted policy (one compiled rollout per pair)."""
    return _roll(proto.config, policy)(state, jax.random.PRNGKey(key), VALUES, steps)


def first_episode(em, world_index=0):
    ep = jax.tree.map(lambda x: np.asarray(x)[:, world_index], em.episode)
    i = int(np.argmax(ep.valid))
    assert ep.valid[i], "no episode finished"
    return {k: getattr(ep, k)[i] for k in ("success", "requests", "cost", "steps")}, i


@pytest.mark.parametrize("algo, teacher", [("ceil", "top_down"), ("ceil", "language"), ("ceil", "performance"),
                                           ("hil", "top_down")])
def test_oracle_talker_hand_counted_corridor(algo, teacher):
    proto = proto_for(algo=algo, teacher=teacher, n_worlds=2)
    s, em = run(proto, "talker", start_on(proto, corridor_world()), 80)
    ep, i = first_episode(em)
    assert ep["success"]
    assert ep["steps"] == HAND["primitives"]
    assert ep["requests"] == HAND["talker_decisions"]
    assert ep["cost"] == pytest.approx(0.01 * HAND["talker_decisions"], abs=1e-5)
    assert i == HAND["talker_decisions"] - 1  # the episode ended on its 69th micro-step
    assert int(np.asarray(em.evaluative).sum()) == 0


def test_flat_talker_hand_counted_corridor():
    """fil utters a* for each of the 44 primitives, then [done]: 45 requests, all correct."""
    proto = proto_for(algo="fil", n_worlds=2)
    _, em = run(proto, "flat_talker", start_on(proto, corridor_world()), 60)
    ep, _ = first_episode(em)
    assert ep["success"] and ep["steps"] == 44 and ep["requests"] == 45
    assert ep["cost"] == pytest.approx(0.45, abs=1e-5)


@pytest.mark.parametrize("algo", ["ceil", "ahil"])
def test_oracle_executor_hand_counted_corridor(algo):
    """[do], 44 silent primitives, [done]: one evaluative request, cost 0.2, score 1."""
    proto = proto_for(algo=algo, n_worlds=2)
    _, em = run(proto, "executor", start_on(proto, corridor_world()), 60)
    ep, i = first_episode(em)
    assert ep["success"] and ep["steps"] == 44 and ep["requests"] == 1
    assert ep["cost"] == pytest.approx(0.2, abs=1e-6)
    assert i == 44 + 1  # [do] + 44 primitives + [done] = 46 micro-steps
    out = jax.tree.map(lambda x: np.asarray(x)[:, 0], em.outcome)
    assert out.valid.sum() >= 1 and out.score[np.argmax(out.valid)] == 1.0
    assert np.asarray(em.instructive)[: i + 1, 0].sum() == 0
    ex = jax.tree.map(lambda x: np.asarray(x)[: i + 1, 0], em.exec)
    assert ex.valid.sum() == 45 and (ex.decision[ex.valid] != P.DO).all()


@pytest.mark.parametrize("teacher", ["top_down", "language", "performance"])
def test_oracle_talker_solves_every_random_episode(teacher):
    proto = proto_for(algo="ceil", teacher=teacher, n_worlds=128)
    s = proto.init(jax.random.PRNGKey(3))
    _, em = run(proto, "talker", s, 400)
    ep = jax.tree.map(np.asarray, em.episode)
    assert ep.valid.sum() >= 256
    assert ep.success[ep.valid].all()
    # every request is correct: cost = 0.01 per request, and requests = primitives + 25
    np.testing.assert_allclose(ep.cost[ep.valid], 0.01 * ep.requests[ep.valid], rtol=1e-5)
    assert (ep.requests[ep.valid] == ep.steps[ep.valid] + 25).all()


def test_oracle_executor_solves_every_random_episode():
    proto = proto_for(algo="ceil", teacher="top_down", n_worlds=128)
    _, em = run(proto, "executor", proto.init(jax.random.PRNGKey(4)), 300)
    ep = jax.tree.map(np.asarray, em.episode)
    assert ep.valid.sum() >= 256 and ep.success[ep.valid].all()
    assert (ep.requests[ep.valid] == 1).all()
    np.testing.assert_allclose(ep.cost[ep.valid], 0.2, rtol=1e-6)


@functools.lru_cache(maxsize=None)
def _step(config):
    return jax.jit(_proto(config).micro_step)


def _one_step(proto, state, u, key=0):
    n = state.conv.depth.shape[0]
    return _step(proto.config)(state, jnp.full(n, u, jnp.int32), jnp.ones(n, bool), jax.random.PRNGKey(key), VALUES)


@pytest.mark.parametrize("beta, pushed", [(0.0, "get_iron"), (1.0, "get_coal")])
def test_paper_example_wrong_get_iron(beta, pushed):
    """Fresh bake_pork: the top-down teacher answers get_coal; get_iron is wrong (0.05)."""
    proto = proto_for(beta=beta, n_worlds=2)
    s0 = start_on(proto, corridor_world())
    s1, em = _one_step(proto, s0, N("get_iron"))
    assert np.asarray(em.instructive).tolist() == [1, 1]
    np.testing.assert_allclose(np.asarray(em.cost), 0.05)
    pend = s1.conv.pending
    assert np.asarray(pend.valid).all() and (np.asarray(pend.label) == N("get_coal")).all()
    assert (np.asarray(pend.decision) == N("get_iron")).all()
    np.testing.assert_allclose(np.asarray(pend.reward), -0.05)
    assert (np.asarray(s1.conv.depth) == 2).all()
    assert (np.asarray(s1.conv.stack_task[:, 1]) == N(pushed)).all()
    # the transition comes out at the next micro-step, with that state as its next state
    s2, em2 = _one_step(proto, s1, P.DONE)
    t = jax.tree.map(np.asarray, em2.transition)
    assert t.valid.all() and not t.terminal.any()
    assert (t.intention == N("bake_pork")).all() and (t.next_intention == N(pushed)).all()
    assert t.has_label.all() and (t.label == N("get_coal")).all()


def test_done_at_a_satisfied_root_ends_a_successful_episode():
    """(That [done] is then the only correct answer, for every teacher: test_protocol_invariants.)"""
    proto = proto_for(n_worlds=2)
    w = corridor_world().replace(inventory=jnp.zeros(R.N_ITEMS, jnp.uint8).at[R.ITEM_ID["baked_pork"]].set(1))
    s0 = start_on(proto, w)
    s1, em = _one_step(proto, s0, P.DONE)
    np.testing.assert_allclose(np.asarray(em.cost), 0.01)
    assert np.asarray(em.episode.valid).all() and np.asarray(em.episode.success).all()
    assert (np.asarray(s1.conv.pending.terminal)).all()


def test_full_stack_refuses_pushes():
    proto = proto_for(beta=1.0, n_worlds=2)
    s0 = start_on(proto, corridor_world())
    conv = s0.conv
    full = jnp.asarray([N("bake_pork")] + [N("get_coal")] * 7, jnp.int32)
    conv = conv.replace(stack_task=jnp.broadcast_to(full, (2, 8)), depth=jnp.full(2, 8, jnp.int32))
    s0 = s0.replace(conv=conv)
    legal = np.asarray(proto.legal(s0))
    assert not legal[:, : T.N_TASKS].any() and legal[:, P.PRIM0:P.DO].all() and legal[:, P.DONE].all()
    # a push anyway is refused: a wasted decision, no request, nothing changes but the count
    s1, em = _one_step(proto, s0, N("make_stone_pickaxe"))
    assert (np.asarray(s1.conv.depth) == 8).all() and (np.asarray(em.instructive) == 0).all()
    assert (np.asarray(s1.conv.decisions) == 1).all() and (np.asarray(s1.conv.world.steps) == 0).all()
    assert not np.asarray(s1.conv.pending.valid).any()
    # a wrong primitive: the teacher answers what can be uttered, a* (RIGHT, toward the stone),
    # not the chain's make_stone_pickaxe; beta=1 applies it
    s1, em = _one_step(proto, s0, P.PRIM0 + R.ACTION_ID["USE_4"])
    np.testing.assert_allclose(np.asarray(em.cost), 0.05)
    assert (np.asarray(s1.conv.pending.label) == P.PRIM0 + R.ACTION_ID["RIGHT"]).all()
    assert (np.asarray(s1.conv.world.agent) == [1, 2]).all() and (np.asarray(s1.conv.depth) == 8).all()


def test_evaluation_is_deterministic_and_separates_policies():
    proto = proto_for(n_worlds=8)
    keys = EV.eval_keys(0, 64)
    ev = EV.make_evaluator(proto, Pol.oracle_executor(), 64)
    known = jnp.asarray(np.ones(T.N_TASKS, bool))
    rate, ok, steps, roots, root_prims = ev(None, known, keys, jax.random.PRNGKey(0))[:5]
    assert rate == 1.0 and ok.all() and (steps > 0).all()
    # the executor walks flat: every primitive step is a root decision, and the root's other
    # decisions are at most one [done] per layout
    assert root_prims == steps.sum() and root_prims <= roots <= root_prims + 64
    rnd = EV.make_evaluator(proto, Pol.random_policy(), 64)
    r1 = rnd(None, known, keys, jax.random.PRNGKey(1))
    r2 = rnd(None, known, keys, jax.random.PRNGKey(1))
    assert r1[0] == r2[0] and np.array_equal(r1[2], r2[2])
    assert r1[0] < 0.2
    assert (r1[2] <= proto.episode_cap).all()
    assert r1.root_decisions == r2.root_decisions and r1.root_primitives == r2.root_primitives
    assert 0 < r1.root_primitive_share < 1  # the random policy both walks and pushes at the root


def test_evaluation_counts_a_policy_that_pushes_at_every_root_decision():
    """A policy that pushes a subtask at every root decision (the first legal one; task 0, an
    illegal no-op, when none is) and executes it with the expert: no root decision is a
    primitive, so the share the metrics report is 0."""
    proto = proto_for(n_worlds=8)
    executor = Pol.oracle_executor()

    def pusher(params, key, conv, legal):
        u, gate = executor(params, key, conv, legal)
        push = jnp.argmax(legal[:, :T.N_TASKS], axis=1).astype(jnp.int32)
        return jnp.where(conv.depth == 1, push, u), gate

    ev = EV.make_evaluator(proto, pusher, 16)(None, jnp.asarray(np.ones(T.N_TASKS, bool)), EV.eval_keys(0, 16),
                                               jax.random.PRNGKey(0))
    assert ev.root_decisions >= 16 and ev.root_primitives == 0 and ev.root_primitive_share == 0.0


def test_beta_mixture_replaces_about_beta_of_the_wrong_decisions():
    """DAgger's mixture (SPEC 6b): with beta = 0.3 a wrong talking decision (get_iron) is replaced
    by the teacher's answer (get_coal) in about 30% of the worlds, and exactly those
    transitions are marked corrected; a correct decision is never replaced, and the teacher's
    acceptance is counted for it only.  The state's beta overrides the configured one."""
    n = 1000
    proto = proto_for(beta=0.0, n_worlds=n)
    s0 = start_on(proto, corridor_world(), n=n).replace(beta=jnp.float32(0.3))
    s1, em = _one_step(proto, s0, N("get_iron"), key=5)
    pushed = np.asarray(s1.conv.stack_task[:, 1])
    assert set(pushed.tolist()) == {N("get_iron"), N("get_coal")}
    share = (pushed == N("get_coal")).mean()
    assert abs(share - 0.3) < 0.05  # ~3.4 standard errors
    np.testing.assert_array_equal(np.asarray(s1.conv.pending.corrected), pushed == N("get_coal"))
    assert int(np.asarray(em.accepted).sum()) == 0 and int(np.asarray(em.instructive).sum()) == n
    s1, em = _one_step(proto, s0, N("get_coal"), key=5)
    assert not np.asarray(s1.conv.pending.corrected).any()
    assert int(np.asarray(em.accepted).sum()) == n


@pytest.mark.parametrize("scale", [None, 1.0])
def test_exec_cap_scale_ends_a_failing_subtask_execution_and_the_episode_goes_on(scale):
    """exec_cap_scale k: an execution of get_wood that only walks into a wall ends after exactly
    round(k * T*(get_wood)) primitive steps, unsatisfied (score 0, one evaluative request, 0.2),
    unwinding to bake_pork and talking again; the episode goes on.  Without it (SPEC 4) the same
    execution is still running.  The main task's execution keeps the episode cap either way."""
    proto = proto_for(n_worlds=2, exec_cap_scale=scale)
    t_star = O.t_star(proto.config.layout_params)
    cap = int(round(1.0 * t_star[N("get_wood")]))
    assert proto.exec_caps[N("bake_pork")] == proto.episode_cap
    assert proto.exec_caps[N("get_wood")] == (cap if scale else proto.episode_cap)
    s, _ = _one_step(proto, start_on(proto, corridor_world()), N("get_wood"))
    s, em = _one_step(proto, s, P.DO)
    assert np.asarray(s.conv.executing).all() and (np.asarray(s.conv.exec_depth) == 2).all()
    for i in range(cap):
        s, em = _one_step(proto, s, P.PRIM0 + R.ACTION_ID["LEFT"])  # (1, 0) is rock: nothing happens
        assert not np.asarray(em.episode.valid).any()
        ended = np.asarray(em.outcome.valid)
        assert ended.all() == (scale is not None and i == cap - 1) and (ended.all() or not ended.any())
    assert (np.asarray(s.conv.world.steps) == cap).all()
    if scale is None:
        assert np.asarray(s.conv.executing).all() and (np.asarray(s.conv.depth) == 2).all()
        return
    assert (np.asarray(em.outcome.score) == 0).all() and (np.asarray(em.outcome.intention) == N("get_wood")).all()
    assert np.asarray(em.evaluative).tolist() == [1, 1]
    np.testing.assert_allclose(np.asarray(em.cost), 0.2)
    assert not np.asarray(s.conv.executing).any() and (np.asarray(s.conv.depth) == 1).all()
    # talking again at bake_pork: the next decision is asked
    s, em = _one_step(proto, s, N("get_coal"))
    assert np.asarray(em.instructive).tolist() == [1, 1] and (np.asarray(s.conv.depth) == 2).all()


# --- silent execution (moved from test_protocol_invariants.py) ------------------------------------

EXEC_LEN = 160


def test_oracle_executor_costs_one_evaluative_request_per_episode():
    """ceil with an oracle executor: [do] at the root, then the expert silently.  Every episode
    succeeds with exactly one request, the evaluative one, priced by the Values of its chunk."""
    proto = P.make(Config(algo="ceil", teacher="top_down", n_worlds=128, bank_size=128))
    chex.clear_trace_counter()
    pol = Pol.oracle_executor()
    roll = jax.jit(chex.assert_max_traces(lambda s, k, v: P.rollout(proto, pol, None, s, k, v, EXEC_LEN), n=1))
    refresh = jax.jit(proto.refresh_bank)
    s = _fresh_state(proto, jax.random.PRNGKey(3))
    total_outcomes = total_episodes = 0
    for i, c_eval in enumerate([0.2, 0.5, 0.125]):
        values = Config(preset="paper").values(cost_evaluate=c_eval)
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


# --- regression: a bug found while writing these tests --------------------------------------------------------

def test_evaluator_treats_an_illegal_decision_as_a_no_op():
    """Regression (protocol.make_evaluator, ``one``): an illegal decision is replaced by -1 and
    must be a no-op; ``is_task = u < T.N_TASKS`` once held for -1 and pushed a bogus intention.

    Reproduction: the oracle executor that first utters [do] (illegal inside an execution) must
    still solve every layout, since that decision is a no-op; with the bug most layouts fail."""
    proto = P.make(Config(n_worlds=8, bank_size=8))
    executor = Pol.oracle_executor()

    def illegal_first(params, key, conv, legal):
        u, gate = executor(params, key, conv, legal)
        return jnp.where(conv.decisions == 0, DO, u).astype(jnp.int32), gate

    # (the expert alone solves 100% of layouts: test_oracle.py and the oracle-executor test above)
    ev = EV.make_evaluator(proto, illegal_first, 8)(None, _known(Config().known_tasks), EV.eval_keys(0, 8),
                                                    jax.random.PRNGKey(0))
    rate, success, steps = ev.rate, ev.success, ev.steps
    assert rate == 1.0, f"one illegal decision derailed the evaluation: success {success}, steps {steps}"
