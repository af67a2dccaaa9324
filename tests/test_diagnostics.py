"""ceil_jax.diagnostics, what the research probes share: the greedy trace and the evaluation with
exploration against the product's own evaluator and the recorded success of a shipped policy,
the oracle talker's replay and the navigation labels against the teacher's and the BFS answers,
and a probe's output line."""
import json
import os

import jax
import numpy as np
import pytest

import hand_built as HB
from ceil_jax import Config
from ceil_jax import diagnostics as D
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import snapshots as SN
from ceil_jax import tasks as T

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CEIL_POLICY = os.path.join(ROOT, "policies", "ceil_performance.npz")


@pytest.fixture(scope="module")
def shipped_ceil():
    """(config, values, label, params, known) of the shipped ceil policy (``snapshots.probe_targets``)."""
    config, values, [(label, path)] = SN.probe_targets(CEIL_POLICY, [], 0)
    params, known = SN.policy_params(path, config)
    return config, values, label, params, known


def test_noisy_evaluator_at_eps_0_reproduces_the_shipped_policys_recorded_success(shipped_ceil):
    """At eps 0 the evaluator is the training's greedy evaluation: on the shipped ceil policy it gives the
    unseen success recorded when the snapshot was taken (0.54 on 100 layouts), from the policy file
    alone.  With eps > 0 two repeats use different keys (their episodes differ), checked on the
    first 8 layouts: a second, smaller evaluator compiles in less time than two noisy evaluations
    of 100 layouts at the tests' XLA flags take to run (~20 s against ~90 s)."""
    config, values, label, params, known = shipped_ceil
    evaluate = D.noisy_evaluator(config, values, config.eval_layouts)
    assert config.eval_layouts == 100 and evaluate(params, known, 0.0).rate == label["eval_success"] == 0.54
    few = D.noisy_evaluator(config, values, 8)
    a, b = (few(params, known, 0.03, r) for r in (1, 2))
    assert a.steps.shape == (8,) and a.steps.tolist() != b.steps.tolist()


def test_the_gate_cannot_reach_the_evaluation_so_the_noisy_probes_tau_changed_nothing(shipped_ceil):
    """Issue 47: research/probes/noisy_eval.py built its values from the defaults, tau 0.5, where
    ceil's and ahil's runs have 0.9.  The test-time evaluation executes the main task from the
    root, and [do] is never legal inside an execution (SPEC 4), so neither tau nor eps_do can
    reach a decision: at eps 0.03, tau 0.9, 0.5 and 0 (the gate open everywhere) give the same
    episodes, step for step, on the shipped ceil policy's first 8 layouts, so the probe's committed
    numbers stand as measured."""
    config, values, _, params, known = shipped_ceil
    runs = []
    for tau in (0.9, 0.5, 0.0):
        ev = D.noisy_evaluator(config, config.values(tau=tau), 8)(params, known, 0.03, 1)
        runs.append((ev.success.tolist(), ev.steps.tolist(), ev.root_decisions))
    assert runs[0] == runs[1] == runs[2]
    assert any(s > 0 for s in runs[0][1])  # (episodes that ran: a comparison that can fail)


def test_trace_greedy_agrees_with_the_greedy_evaluation(shipped_ceil):
    """The trace runs its own greedy loop; on the shipped ceil policy's first 8 layouts its success,
    its episodes at the primitive cap and its decisions at the root are the product evaluator's
    (``evaluation.make_evaluator`` at eps 0); the teacher accepts a share of its decisions in (0, 1)."""
    config, values, _, params, known = shipped_ceil
    ev = D.noisy_evaluator(config, values, 8)(params, known, 0.0)
    tr = D.trace_greedy(params, config, values, 8, known=known)
    cap = P.make(config).episode_cap
    assert 0 < ev.rate < 1 and tr["trace_success"] == ev.rate
    assert tr["episodes_at_primitive_cap"] == float(np.mean(ev.steps >= cap))
    assert tr["root_decisions"] == ev.root_decisions
    assert 0 < tr["decisions_accepted_by_teacher"] < 1


def test_evaluation_start_executes_the_main_task_at_the_root():
    """Every test-time start is a fresh conversation inside the execution of the main task alone."""
    import jax.numpy as jnp
    from ceil_jax import conversation as CV
    config = Config(algo="hil")
    conv = D.evaluation_start(P.make(config), 3)
    top, _ = jax.vmap(CV.top)(conv)
    assert conv.executing.tolist() == [True] * 3 and conv.exec_depth.tolist() == [1] * 3
    assert conv.depth.tolist() == [1] * 3 and top.tolist() == [config.task_id] * 3
    assert jnp.all(conv.world.inventory == 0) and conv.world.steps.tolist() == [0] * 3


def test_require_hierarchical_names_the_flat_learners():
    for algo in D.HIERARCHICAL:
        D.require_hierarchical(Config(algo=algo), "run")
    for algo in ("fil", "frl"):
        with pytest.raises(ValueError, match=f"hierarchical learners \\(ceil, ahil, hil\\), run is {algo}"):
            D.require_hierarchical(Config(algo=algo), "run")


def test_expert_replay_holds_only_the_teachers_answers():
    """The oracle talker decides as the top-down teacher would: at least the asked-for number of
    records, every one of them a labelled transition whose label is the decision taken."""
    config = Config(algo="hil", n_worlds=4)
    proto = P.make(config)
    rep, _, _ = D.expert_replay(proto, config, config.values(), proto.init(jax.random.PRNGKey(0)),
                                jax.random.PRNGKey(1), 200)
    n = int(RB.total(rep))
    r = jax.tree.map(lambda x: np.asarray(x)[:n], rep.records)
    assert n >= 200 and (r.kind == RB.TRANSITION).all() and r.has_label.all()
    assert (r.label == r.decision).all()


def test_shortest_moves_and_navigation_labels():
    """The hand-built pork world's one stone is reached from (5, 3) by going UP (every other first
    move is longer); the navigation samples' labels are moves, each the first of the shortest ones,
    under the intentions they were drawn from."""
    w = HB.pork_world()
    good = D.shortest_moves(w.cells[None], w.agent[None], np.array([T.index("get_stone")]))
    assert good.tolist() == [[True, False, False, False]]
    intentions = np.array([T.index(n) for n in ("get_stone", "get_wood", "make_stick")], np.int32)
    cells, agent, intent, act = D.navigation_samples(jax.random.PRNGKey(3), 64, intentions, T.index("bake_pork"))
    assert 0 < len(act) <= 64 and cells.shape == (len(act), 10, 10) and agent.shape == (len(act), 2)
    assert set(intent.tolist()) <= set(intentions.tolist()) and ((act >= 0) & (act < 4)).all()
    good = D.shortest_moves(cells, agent, intent)
    assert good[np.arange(len(act)), act].all() and (np.argmax(good, axis=1) == act).all()


def test_emit_prints_the_echo_and_appends_the_line(tmp_path, capsys):
    """The line goes to the JSONL file (its folder made), the echo (or the line) to stdout; without a
    file only stdout; a value JSON cannot hold is written as its str."""
    out = str(tmp_path / "new" / "probe.jsonl")
    D.emit({"run": "a", "windows": [1, 2]}, out, echo={"run": "a"})
    D.emit({"run": "b", "shape": np.float32(0.5).dtype}, out)
    D.emit({"run": "c"}, None)
    assert [json.loads(x) for x in open(out)] == [{"run": "a", "windows": [1, 2]}, {"run": "b", "shape": "float32"}]
    assert [json.loads(x) for x in capsys.readouterr().out.splitlines()] == [
        {"run": "a"}, {"run": "b", "shape": "float32"}, {"run": "c"}]
