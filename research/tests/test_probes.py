"""The research scripts (research/README.md): each imports only the installed ``ceil_jax`` and
answers ``--help`` (in-process: no JAX start-up per script), and the probes' own counting,
summaries and refusals on hand-made inputs.  What they measured is in docs/results.md, from
their committed results.  Run with the product's suite (pyproject.toml's testpaths)."""
import functools
import glob
import importlib.util
import json
import os
import re
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCRIPTS = sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "research", "*.py"))
                 + glob.glob(os.path.join(ROOT, "research", "probes", "*.py")) if not p.endswith("__init__.py"))


@functools.cache
def _load(relpath: str):
    """The file ``relpath`` (from the repository root) as a module, loaded by its path."""
    name = "research_" + relpath.replace(os.sep, "_").removesuffix(".py")
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, relpath))
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def probe(name: str):
    return _load(os.path.join("research", "probes", f"{name}.py"))


def test_the_scripts_are_found():
    names = {os.path.basename(p) for p in SCRIPTS}
    assert {"learning_curve.py", "navigation_probe.py", "eval_trace.py", "noisy_eval.py", "root_gate.py"} <= names
    assert len(SCRIPTS) >= 17


@pytest.mark.parametrize("path", SCRIPTS)
def test_each_script_imports_and_answers_help(path, monkeypatch, capsys):
    module = _load(path)
    monkeypatch.setattr(sys, "argv", [os.path.basename(path), "--help"])
    with pytest.raises(SystemExit) as stop:
        module.main()
    assert stop.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_research_imports_only_the_package():
    """No script under research/ edits the import path or imports another research script: what
    they share lives in ceil_jax (diagnostics, snapshots)."""
    this = os.path.abspath(__file__)
    bad = re.compile(r"sys\.path|^\s*(from|import)\s+research\b|import_module\(\s*['\"]research", re.M)
    paths = [p for p in glob.glob(os.path.join(ROOT, "research", "**", "*.py"), recursive=True) if p != this]
    assert len(paths) >= 17
    found = [os.path.relpath(p, ROOT) for p in paths if bad.search(open(p).read())]
    assert found == []


def _fake_run(folder, algo):
    """A run folder's config.json (config and values) and snapshot index at 0 and 30720, no snapshot files."""
    from ceil_jax import Config
    os.makedirs(os.path.join(folder, "checkpoints", "evals"))
    config = Config(algo=algo)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump({"config": config.as_dict(), "values": config.values().as_dict()}, f)
    with open(os.path.join(folder, "checkpoints", "evals", "index.jsonl"), "w") as f:
        for r in (0, 30720):
            f.write(json.dumps({"file": f"r{r:012d}_lane0.npz", "lane": 0, "requests": r, "eval_success": 0.0}) + "\n")


def test_eval_trace_refuses_a_snapshot_the_run_does_not_have_and_a_flat_learner(tmp_path, capsys):
    """Before anything is traced: a request count with no snapshot is named beside the ones the run
    has; a flat learner's run is refused (the trace reads the intention stack)."""
    trace = probe("eval_trace")
    _fake_run(str(tmp_path / "hil"), "hil")
    out = str(tmp_path / "trace.jsonl")
    assert trace.main([str(tmp_path / "hil"), "30720", "60000", "--out", out]) == 2
    assert "has no snapshot at [60000]; it has [0, 30720]" in capsys.readouterr().err
    assert trace.main([str(tmp_path / "hil"), "0", "--lane", "1", "--out", out]) == 2
    assert "lane 1 has no snapshot at [0]; it has []" in capsys.readouterr().err
    _fake_run(str(tmp_path / "fil"), "fil")
    assert trace.main([str(tmp_path / "fil"), "0", "--out", out]) == 2
    assert "hierarchical learners (ceil, ahil, hil), " in capsys.readouterr().err
    assert trace.main([str(tmp_path / "nothing"), "0", "--out", out]) == 2
    assert "error: " in capsys.readouterr().err
    assert not os.path.exists(out)


def test_greedy_loop_refuses_a_snapshot_the_run_does_not_have_and_a_flat_learner(tmp_path, capsys):
    loop = probe("greedy_loop")
    _fake_run(str(tmp_path / "ceil"), "ceil")
    out = str(tmp_path / "loop.jsonl")
    assert loop.main([str(tmp_path / "ceil"), "30720", "--compare", "0", "5", "--out", out]) == 2
    assert "has no snapshot at [5]; it has [0, 30720]" in capsys.readouterr().err
    _fake_run(str(tmp_path / "frl"), "frl")
    assert loop.main([str(tmp_path / "frl"), "0", "--out", out]) == 2
    assert "hierarchical learners (ceil, ahil, hil), " in capsys.readouterr().err
    assert not os.path.exists(out)


def test_noisy_eval_refuses_what_it_cannot_evaluate_before_compiling(tmp_path, capsys):
    """A missing snapshot is named beside the ones the run has; request counts with a policy file,
    a run folder without them, an eps outside [0, 1] and a flat learner are refused; nothing is written."""
    ne = probe("noisy_eval")
    _fake_run(str(tmp_path / "ahil"), "ahil")
    out = str(tmp_path / "ne.jsonl")
    assert ne.main([str(tmp_path / "ahil"), "30720", "7", "--out", out]) == 2
    assert "lane 0 has no snapshot at [7]; it has [0, 30720]" in capsys.readouterr().err
    assert ne.main([str(tmp_path / "ahil"), "--out", out]) == 2
    assert "is a run folder: name the request counts" in capsys.readouterr().err
    assert ne.main([os.path.join(ROOT, "policies", "ceil_performance.npz"), "0", "--out", out]) == 2
    assert "is one policy file; request counts choose snapshots of a run folder" in capsys.readouterr().err
    assert ne.main([str(tmp_path / "ahil"), "0", "--eps", "0", "1.5", "--out", out]) == 2
    assert "--eps must lie in [0, 1] (got [1.5])" in capsys.readouterr().err
    _fake_run(str(tmp_path / "fil"), "fil")
    assert ne.main([str(tmp_path / "fil"), "0", "--out", out]) == 2
    assert "hierarchical learners (ceil, ahil, hil), " in capsys.readouterr().err
    assert not os.path.exists(out)


def test_every_committed_measurement_line_names_its_run():
    """The probes' and the navigation probe's JSON lines carry the ``run`` that produced them."""
    paths = [os.path.join(ROOT, "research", "results", "navigation_probe.jsonl")] + sorted(
        glob.glob(os.path.join(ROOT, "research", "results", "probes", "*.jsonl")))
    assert len(paths) >= 2
    for path in paths:
        lines = [json.loads(line) for line in open(path)]
        assert lines and all(isinstance(x.get("run"), str) and x["run"] for x in lines), path


def test_transition_labels_counts_each_window_by_hand():
    """Five records in windows of 2: a talked task, a labelled wrong primitive answered PICKUP, a
    labelled right PICKUP, an unlabelled primitive and [do]."""
    import numpy as np
    from ceil_jax.decisions import DO, DONE, PRIM0
    tl = probe("transition_labels")
    up, pick = PRIM0, tl.PICKUP
    assert pick != up and PRIM0 <= pick < DO
    dec = np.array([3, up, pick, up + 1, DO])
    has = np.array([True, True, True, False, False])
    lab = np.array([3, pick, pick, 0, 0])
    corr = np.array([False, True, False, False, False])
    w = tl.windows(dec, has, lab, corr, 2)
    assert [(x["from"], x["to"]) for x in w] == [(0, 2), (2, 4), (4, 5)]
    assert [x["primitive_share"] for x in w] == [0.5, 1.0, 0.0]
    assert [x["labelled_primitives"] for x in w] == [1, 1, 0]
    assert [x["labelled_primitives_wrong"] for x in w] == [1, 0, 0]
    assert [x["pickup_labels"] for x in w] == [1, 1, 0]
    assert [x["corrected_share"] for x in w] == [0.5, 0.0, 0.0]
    assert [x["done_labels"] for x in w] == [0, 0, 0] and "task_records" not in w[0]
    # the same records with intentions 7 / 7 / 2 / 7 / 7, one [done] label on the last (labelled) one
    has2, lab2 = has.copy(), lab.copy()
    has2[4], lab2[4] = True, DONE
    w = tl.windows(dec, has2, lab2, corr, 2, np.array([7, 7, 2, 7, 7]), 7)
    assert [x["done_labels"] for x in w] == [0, 0, 1]
    assert [(x["task_records"], x["task_labels"], x["task_done_labels"]) for x in w] == [(2, 2, 0), (1, 0, 0), (1, 1, 1)]


def test_greedy_loop_sees_a_decision_that_changes_nothing():
    """``_unchanged`` on hand-built worlds (executing bake_pork at the root): PICKUP on an empty
    cell changes nothing; PICKUP on a tree (the inventory) and a move (the agent) change the state."""
    import jax
    import jax.numpy as jnp
    from ceil_jax import Config
    from ceil_jax import protocol as P
    from ceil_jax import tasks as T
    HB = _load(os.path.join("tests", "hand_built.py"))  # the product tests' hand-built worlds
    loop = probe("greedy_loop")
    proto = P.make(Config(algo="ceil"))
    worlds = HB.stack([HB.pork_world(), HB.tree_world(), HB.pork_world()])
    conv = jax.vmap(proto.new_conversation)(worlds)
    conv = conv.replace(executing=jnp.ones(3, bool), exec_depth=jnp.ones(3, jnp.int32))
    name = {n: i for i, n in enumerate(P.DECISION_NAMES)}
    u = jnp.array([name["PICKUP"], name["PICKUP"], name["UP"]], jnp.int32)
    known = proto.init(jax.random.PRNGKey(0)).known
    a = jax.vmap(proto.advance, in_axes=(0, 0, None, 0, None, None, None))(
        conv, u, jnp.array(False), jax.random.split(jax.random.PRNGKey(1), 3), known, jnp.zeros(T.N_TASKS), Config(preset="paper").values())
    assert loop._unchanged(conv, a.conv).tolist() == [True, False, False]


def test_replay_loops_counts_pickups_that_change_nothing_by_hand():
    """Six hand-made records: an execution's PICKUP on an empty cell (the no-op, its execution
    satisfied), its PICKUP on a tree and a move onto floor (not no-ops), a talking transition's
    PICKUP on an empty cell (not an EXEC record), another intention's no-op (not counted), and a
    move UP into the wall (a no-op of any action, not a PICKUP; its execution failed)."""
    import numpy as np
    from ceil_jax import protocol as P
    from ceil_jax import replay as RB
    from ceil_jax import rules as R
    from ceil_jax import tasks as T
    loops = probe("replay_loops")
    n = 6
    cells = np.full((n, R.SIZE, R.SIZE), R.EMPTY, np.uint8)
    cells[:, 0, :] = R.BLOCK  # the top wall
    cells[1, 2, 2] = R.OBJECT_ID["tree"]
    agent = np.full((n, 2), 2, np.uint8)
    agent[5] = (1, 2)  # right under the wall
    wood, stone = T.index("get_wood"), T.index("get_stone")
    up, pick = P.PRIM0 + R.ACTIONS.index("UP"), P.PRIM0 + R.PICKUP
    recs = {"kind": np.array([RB.EXEC, RB.EXEC, RB.EXEC, RB.TRANSITION, RB.EXEC, RB.EXEC], np.uint8),
            "intention": np.array([wood, wood, wood, wood, stone, wood], np.int32),
            "decision": np.array([pick, pick, up, pick, pick, up], np.int32),
            "exec_id": np.array([7, 7, 8, -1, 9, 8], np.int32), "agent": agent, "cells": cells,
            "inventory": np.zeros((n, R.N_ITEMS), np.uint8)}
    got = loops.count(recs, np.array([7, 8, 9, -1], np.int32), np.array([1.0, 0.0, 1.0, 0.0], np.float32), wood)
    assert got["exec_records"] == 5 and got["records_of_intention"] == 4 and got["noop_pickups"] == 1
    assert got["noop_share"] == 0.25 and got["executions"] == 2 and got["executions_with_noop"] == 1
    assert got["noop_score_mean"] == 1.0 and got["noop_pickups_in_satisfied_executions"] == 1
    assert got["noop_any"] == 2 and got["noop_any_share"] == 0.5 and got["noop_any_in_satisfied_executions"] == 1
    assert got["noop_by_action"] == {"UP": [1, 2], "PICKUP": [1, 2]}


def test_replay_exec_lengths_by_hand():
    """Hand-made records: execution 2 is the oldest kept in the EXEC ring (its first decisions may
    be overwritten: left out), 3 is bake_pork in one decision (score 1), 4 is bake_pork in 12
    decisions under three intentions (score 0.25), 5 is get_wood (another intention)."""
    import numpy as np
    from ceil_jax import replay as RB
    from ceil_jax import tasks as T
    loops = probe("replay_loops")
    pork, wood, pig, coal = (T.index(n) for n in ("bake_pork", "get_wood", "hit_pig", "get_coal"))
    rows = [(RB.EXEC, pork, 2, 0.0), (RB.OUTCOME, pork, 2, 1.0), (RB.EXEC, pork, 3, 0.0), (RB.OUTCOME, pork, 3, 1.0)]
    rows += [(RB.EXEC, (pork, pig, coal)[i % 3], 4, 0.0) for i in range(12)] + [(RB.OUTCOME, pork, 4, 0.25)]
    rows += [(RB.EXEC, wood, 5, 0.0), (RB.OUTCOME, wood, 5, 1.0), (RB.TRANSITION, pork, -1, 0.0)]
    kind, inten, eid, score = (np.array(c) for c in zip(*rows))
    recs = {"kind": kind.astype(np.uint8), "intention": inten.astype(np.int32), "exec_id": eid.astype(np.int32),
            "score": score.astype(np.float32)}
    got = loops.lengths(recs, pork)
    assert got["executions"] == 2 and got["decisions_median"] == 6.5 and got["score_mean"] == 0.625
    assert got["decisions_1-2"] == [1, 1.0] and got["decisions_11-50"] == [1, 0.25]
    assert got["decisions_3-10"] == [0, None] and got["decisions_51+"] == [0, None]
    assert loops.lengths(recs, wood)["executions"] == 1


def test_root_gate_summarises_a_hand_made_start():
    """Four layouts, tau 0.5: estimates 0.2 / 0.5 / 0.9 / 0.4, solved yes / no / yes / yes; the gate
    opens at 0.5 and 0.9 (>= tau), so half open, success 1/2 where open and 2/2 where shut."""
    rg = probe("root_gate")
    s = rg.summarise([0.2, 0.5, 0.9, 0.4], [True, False, True, True], 0.5, ["get_coal", "hit_pig"])
    assert s["layouts"] == 4 and s["gate_open_share"] == 0.5 and s["estimate_mean"] == 0.5
    assert s["success"] == 0.75 and s["success_where_open"] == 0.5 and s["success_where_shut"] == 1.0
    assert s["shut_decisions"] == {"get_coal": 1, "hit_pig": 1}
    assert rg.summarise([0.1], [False], 0.9, ["get_coal"])["success_where_open"] is None


def test_root_gate_summarises_j_coms_values_by_hand():
    """Q_com([do]) -0.2, -0.2, -0.2 against the picked talk's -0.5, -0.1, -0.3: [do] wins at 2 of 3."""
    s = probe("root_gate").q_com_summary([-0.2, -0.2, -0.2], [-0.5, -0.1, -0.3])
    assert s == {"q_com_do_mean": -0.2, "q_com_talk_mean": -0.3, "q_com_do_wins_share": round(2 / 3, 4)}


def test_root_gate_refuses_a_learner_without_a_gate_before_compiling(capsys, tmp_path):
    """hil has no [do] gate: the shipped hil policy is refused with a one-line error naming ceil and ahil."""
    rg = probe("root_gate")
    out = str(tmp_path / "x.jsonl")
    assert rg.main([os.path.join(ROOT, "policies", "hil_performance.npz"), "--out", out]) == 2
    assert "has no [do] gate (the gated learners: ceil, ahil)" in capsys.readouterr().err
    assert not os.path.exists(out)
    assert rg.main([os.path.join(ROOT, "policies", "ceil_performance.npz"), "--tau", "1.5", "--out", out]) == 2
    assert "--tau must lie in [0, 1]" in capsys.readouterr().err


def test_main_task_executions_splits_by_the_inventory_at_do_by_hand():
    """Five transitions, main task 9, in windows of 3: [do] on 9 with nothing held (the start), [do]
    on 9 holding one item, [do] on another task with nothing held, a primitive on 9, [do] on 9
    with nothing held; and three outcomes of 9 / 9 / 2 scored 1 / 0 / 1, the first two from the
    start and holding an item."""
    import numpy as np
    from ceil_jax.decisions import DO, PRIM0
    mt = probe("main_task_executions")
    inv = np.zeros((5, 4), np.uint8)
    inv[1, 2] = 1
    dec, it = np.array([DO, DO, DO, PRIM0, DO]), np.array([9, 9, 3, 9, 9])
    w = mt.windows(dec, it, inv, 9, 3)
    assert [(x["from"], x["to"], x["do_main_from_start"], x["do_main_after_progress"]) for x in w] == [(0, 3, 1, 1), (3, 5, 1, 0)]
    oinv = np.zeros((3, 4), np.uint8)
    oinv[1, 0] = 2
    o = mt.outcomes(np.array([9, 9, 2]), oinv, np.array([1.0, 0.0, 1.0]), 9)
    assert o == {"outcomes_held": 3, "main_from_start": 1, "main_from_start_score": 1.0,
                 "main_after_progress": 1, "main_after_progress_score": 0.0}


def test_flat_q_refuses_an_unknown_intention_and_a_missing_snapshot(tmp_path, capsys):
    fq = probe("flat_q")
    _fake_run(str(tmp_path / "hil"), "hil")
    out = str(tmp_path / "fq.jsonl")
    assert fq.main([str(tmp_path / "hil"), "0", "--intention", "get_stones", "--out", out]) == 2
    assert "--intention 'get_stones' is not a task; one of get_wood, " in capsys.readouterr().err
    assert fq.main([str(tmp_path / "hil"), "5", "--out", out]) == 2
    assert "no snapshot at [5]" in capsys.readouterr().err
    assert not os.path.exists(out)


def test_flat_q_scores_a_q_head_that_cannot_tell_moves_apart():
    """A network whose Q head is all zeros: spread 0, greedy UP at every start state, accepted
    exactly where the oracle's expert move (oracle.valid_chain, not teachers.judge) is UP; a freshly
    initialised network tells the moves apart a little (spread > 0)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from ceil_jax import Config, evaluation as EV, network as N, oracle as O, rules as R, tasks as T, world as W
    fq = probe("flat_q")
    config = Config(algo="hil")
    net = N.for_config(config)
    params = N.init_params(jax.random.PRNGKey(1), net)
    heads = [k for k, v in params.items() if k.startswith("Dense") and v["kernel"].shape[-1] == N.N_DECISIONS]
    assert len(heads) == 1
    zero = dict(params) | {heads[0]: jax.tree.map(jnp.zeros_like, params[heads[0]])}
    n, stone = 24, T.index("get_stone")
    flat = fq.score(zero, net, config, stone, n)
    assert flat["moves_q_spread_mean"] == 0.0 and flat["moves_q_spread_max"] == 0.0 and flat["moves_q_mean"] == 0.0
    worlds = jax.vmap(W.reset, in_axes=(0, None, None))(EV.eval_keys(config.eval_seed, n), config.task_id, config.layout_params)
    a_star = np.asarray(jax.vmap(O.valid_chain, in_axes=(0, None, None))(worlds, stone, 0)[2])
    assert flat["greedy_move_accepted"] == round(float(np.mean(a_star == R.ACTIONS.index("UP"))), 3)
    assert 0 <= flat["encoder_alive"] <= 64
    assert fq.score(params, net, config, stone, n)["moves_q_spread_mean"] > 0.0


def test_dormant_by_intention_counts_a_layer_silenced_under_one_intention_only(tmp_path, capsys):
    """A network whose second convolution is silenced under get_wood alone: the first
    convolution's channel 0 reads only the early get_wood plane (weight 1e4) and every channel of
    the second reads it with weight -1e4 (bias 1).  0 of its 32 units alive under get_wood (all
    32 dormant by ReDo's score), all 32 under get_stone and in the mixed batch; a bad
    --intentions entry is refused naming the tasks."""
    import jax
    import jax.numpy as jnp
    from ceil_jax import Config, network as N, tasks as T
    dbi = probe("dormant_by_intention")
    config = Config(algo="hil", encoder=(16, 32, 64, 64), norm="none", intention_input="early")
    net = N.for_config(config)
    params = N.init_params(jax.random.PRNGKey(2), net)
    live = dbi.count(params, net, config, ["get_wood", "get_stone"], 12, 0.1)
    assert live["get_wood"]["alive"]["Conv_3"] > 0 and live["get_stone"]["alive"]["Conv_3"] > 0
    c0 = params["Conv_0"]["kernel"].at[...].set(0.0).at[0, 0, 16 + T.index("get_wood"), 0].set(1e4)
    c1 = params["Conv_1"]["kernel"].at[:, :, 0, :].set(-1e4)
    p = dict(params) | {"Conv_0": {**params["Conv_0"], "kernel": c0, "bias": jnp.zeros(16)},
                        "Conv_1": {**params["Conv_1"], "kernel": c1, "bias": jnp.full(32, 1.0)}}
    got = dbi.count(p, net, config, ["get_wood", "get_stone"], 12, 0.1)
    assert got["get_wood"]["alive"]["Conv_1"] == 0 and got["get_wood"]["redo"]["Conv_1"] == 32
    assert got["get_stone"]["alive"]["Conv_1"] == 32
    assert got["mixed"]["alive"]["Conv_1"] == 32  # alive under get_stone, so alive in the mixed batch
    assert dbi.main([str(tmp_path / "none"), "0", "--intentions", "get_wod", "--out", str(tmp_path / "o.jsonl")]) == 2
    assert "['get_wod'] not tasks; each one of get_wood" in capsys.readouterr().err


def test_the_cost_sweep_summarises_each_price_and_seed_by_its_last_interval():
    """cost_sweep.summarise on a hand-made sweep table: per (price, seed), the last row's
    evaluative share of its interval's requests, level IV's share of its utterances, its cost and
    requests per episode, the final and the best success."""
    cs = _load(os.path.join("research", "cost_sweep.py"))

    def row(ci, seed, requests, evaluative, level_iv, success):
        return {"cost_index": ci, "seed": seed, "requests": requests, "cost_correct": 0.01, "cost_wrong": 0.05,
                "cost_evaluate": (0.2, 1.0)[ci], "instructive_requests": 90, "evaluative_requests": evaluative,
                "level_I": 60, "level_II": 10, "level_III": 10, "level_IV": level_iv, "cost_per_episode": 0.5 + ci,
                "requests_per_episode": 30.0 - ci, "eval_success": success}

    table = [row(1, 0, 200, 5, 0, 0.3), row(0, 0, 100, 0, 0, 0.6), row(0, 0, 200, 10, 20, 0.4), row(1, 0, 100, 0, 0, 0.1)]
    lines = cs.summarise(table)
    assert [(ln["cost_index"], ln["seed"], ln["requests"]) for ln in lines] == [(0, 0, 200), (1, 0, 200)]
    first, second = lines
    assert first["execution_share"] == 10 / 100 and first["level_IV_share"] == 20 / 100
    assert (first["final_success"], first["best_success"]) == (0.4, 0.6)  # the best is not the last
    assert second["execution_share"] == 5 / 95 and second["level_IV_share"] == 0.0
    assert (second["cost_evaluate"], second["cost_per_episode"], second["requests_per_episode"]) == (1.0, 1.5, 29.0)
    # --replot draws the figure again from a finished sweep's summary.jsonl; a folder without one
    # is refused with one line and exit 2
    import json
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "summary.jsonl"), "w") as f:
            for ln in lines:
                cfg = {"algo": "ceil", "task": "get_coal", "teacher": "performance", "seeds": 1, "budget": 200}
                f.write(json.dumps(ln | {"config": cfg}) + "\n")
        assert cs.main(["--replot", "--out", d]) == 0
        assert os.path.getsize(os.path.join(d, "cost_sweep.png")) > 1000
        assert cs.main(["--replot", "--out", os.path.join(d, "none")]) == 2


def test_fingerprint_fields_and_compare(tmp_path, capsys):
    """research/fingerprint.py: --field NAME=VALUE read as JSON else a string, refused without
    '='; --compare names the leaves that differ and exits 1, 0 where all agree."""
    fp = _load(os.path.join("research", "fingerprint.py"))
    assert fp._field("seeds=3") == ("seeds", 3) and fp._field("idle_lanes=skip") == ("idle_lanes", "skip")
    assert fp._field("encoder=[16,32,64,64]") == ("encoder", [16, 32, 64, 64])
    with pytest.raises(SystemExit, match="give NAME=VALUE"):
        fp._field("seeds")
    line = lambda leaves, rows: json.dumps({"run": "ceil", "leaves": leaves, "rows": rows})  # noqa: E731
    a, b, c = (tmp_path / n for n in ("a.jsonl", "b.jsonl", "c.jsonl"))
    a.write_text(line({"params['w']": "1", "replay['x']": "2"}, "r") + "\n")
    b.write_text("done: not json\n" + line({"params['w']": "1", "replay['x']": "2"}, "r") + "\n")
    c.write_text(line({"params['w']": "9", "replay['x']": "2"}, "r") + "\n")
    assert fp.compare(str(a), str(b)) == 0
    assert "ceil: 2 leaves, 0 differ; metric rows identical" in capsys.readouterr().out
    assert fp.compare(str(a), str(c)) == 1
    assert "ceil: 2 leaves, 1 differ; metric rows identical (params['w'])" in capsys.readouterr().out
