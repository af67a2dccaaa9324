"""ceil_jax.snapshots as the probes and experiments/ship_policies.py use it: what a probe pointed at
a run folder or a policy file reads (the run's own configuration and values), a policy file's
configuration, and shipping the snapshot closest to a common success, on hand-written run
folders."""
import importlib.util
import json
import os
import sys

import numpy as np
import pytest

from ceil_jax import Config
from ceil_jax import snapshots as SN
from ceil_jax.network import PAPER_ENCODER

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _script(name):
    """A script of experiments/ as a module."""
    spec = importlib.util.spec_from_file_location(f"experiments_{name}", os.path.join(ROOT, "experiments", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run_folder(folder, config: Config, snapshots, values=None):
    """A run folder as experiments/run.py writes it: config.json (``values`` over the config's own)
    and one snapshot file per (requests, success) of lane 0, its parameters all ``requests``."""
    evals = os.path.join(folder, SN.FOLDER)
    os.makedirs(evals)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump({"config": config.as_dict(), "values": config.values(**(values or {})).as_dict()}, f)
    lines = [{"file": f"r{r:012d}_lane0.npz", "lane": 0, "requests": r, "eval_success": s} for r, s in snapshots]
    with open(os.path.join(evals, SN.INDEX), "w") as f:
        f.writelines(json.dumps(x) + "\n" for x in lines)
    for x in lines:
        np.savez(os.path.join(evals, x["file"]), known=np.ones(3, bool), rho=np.zeros(3, np.float32),
                 **{"params/['w']": np.full(2, x["requests"], np.float32)})
    return str(folder)


def test_probe_targets_of_a_run_folder_are_its_snapshots_under_its_own_values(tmp_path):
    """A run with tau 0.7 (its preset's is 0.3): the probe reads tau 0.7, the run's configuration, one
    label and file per request count asked for, in that order; what is missing is named."""
    run = _run_folder(tmp_path / "ahil_run", Config(algo="ahil", teacher="performance"), ((0, 0.0), (30720, 0.3)),
                      {"tau": 0.7})
    config, values, snaps = SN.probe_targets(run, [30720, 0], 0)
    assert (config.algo, config.teacher) == ("ahil", "performance") and Config(algo="ahil").values().tau == np.float32(0.3)
    assert values.tau == np.float32(0.7) and values.as_dict()["tau"] == 0.7
    assert [label for label, _ in snaps] == [{"run": "ahil_run", "lane": 0, "requests": 30720, "eval_success": 0.3},
                                             {"run": "ahil_run", "lane": 0, "requests": 0, "eval_success": 0.0}]
    assert [os.path.basename(p) for _, p in snaps] == ["r000000030720_lane0.npz", "r000000000000_lane0.npz"]
    with pytest.raises(SN.SnapshotError, match=r"lane 0 has no snapshot at \[7\]; it has \[0, 30720\]"):
        SN.probe_targets(run, [0, 7], 0)
    with pytest.raises(SN.SnapshotError, match=r"lane 1 has no snapshot at \[0\]; it has \[\]"):
        SN.probe_targets(run, [0], 1)
    with pytest.raises(SN.SnapshotError, match="is a run folder: name the request counts"):
        SN.probe_targets(run, [], 0)
    with pytest.raises(SN.SnapshotError, match="not a run folder with a readable config.json"):
        SN.probe_targets(str(tmp_path / "nothing"), [0], 0)


def test_probe_targets_of_a_policy_file_is_its_meta(tmp_path):
    """The shipped ceil policy: its meta's fields make the configuration (the network fields it
    predates: the paper encoder, the shared J_com and ReLU), the values are that configuration's, the
    label is its meta's; request counts and a snapshot file without meta are refused."""
    path = os.path.join(ROOT, "policies", "ceil_performance.npz")
    _, meta = SN.read(path)
    assert "encoder" not in meta and "jcom" not in meta and "activation" not in meta
    config, values, [(label, file)] = SN.probe_targets(path, [], 0)
    expected = Config(algo="ceil", teacher="performance", preset=meta["preset"], task=meta["task"],
                      success_head=meta["success_head"], kernel_init=meta["kernel_init"],
                      intention_input=meta["intention_input"], norm=meta["norm"], encoder=PAPER_ENCODER, jcom="shared",
                      activation="relu")
    assert config == expected and values == expected.values() and file == path
    assert label == {"run": "ceil_performance.npz", "lane": meta["lane"], "requests": meta["requests"],
                     "eval_success": meta["eval_success"], "source": meta["source"]}
    assert SN.policy_config(meta | {"encoder": [8, 16, 64], "jcom": "head"}).encoder == (8, 16, 64)
    with pytest.raises(SN.SnapshotError, match="is one policy file; request counts choose snapshots of a run folder"):
        SN.probe_targets(path, [0], 0)
    run = _run_folder(tmp_path / "run", Config(algo="ceil"), ((0, 0.0),))
    with pytest.raises(SN.SnapshotError, match="is a run's snapshot file without meta"):
        SN.probe_targets(os.path.join(run, SN.FOLDER, "r000000000000_lane0.npz"), [], 0)


def test_ship_policies_ships_the_closest_snapshot_and_refuses_one_too_far(monkeypatch, tmp_path, capsys):
    """Two snapshots (success 0.0 and 0.3): with target 0.5 and the default gap 0.1 nothing is
    shipped and the refusal names the closest and best success; with --max-gap 0.25 the 0.3 one
    is written, with its meta and a SHA256SUMS line; a folder of another teacher is refused."""
    ship = _script("ship_policies")
    _run_folder(tmp_path / "runs" / "scratch_perf_ahil_s0", Config(algo="ahil", teacher="performance"),
                ((0, 0.0), (30720, 0.3)))
    monkeypatch.chdir(tmp_path)
    assert ship.main(["--success", "0.5", "--algos", "ahil", "--out", "pol"]) == 2
    assert "closest 0.3, best 0.3); nothing shipped" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "pol" / "ahil_performance.npz")
    assert ship.main(["--success", "0.5", "--algos", "ahil", "--out", "pol", "--max-gap", "0.25"]) == 0
    arrays, meta = SN.read(str(tmp_path / "pol" / "ahil_performance.npz"))
    assert meta["requests"] == 30720 and meta["eval_success"] == 0.3 and meta["algo"] == "ahil"
    assert arrays["params/['w']"].tolist() == [30720.0, 30720.0]
    assert (tmp_path / "pol" / "SHA256SUMS").read_text().endswith("  ahil_performance.npz\n")
    _run_folder(tmp_path / "runs" / "scratch_perf_ceil_s0", Config(algo="ceil", teacher="top_down"), ((0, 0.5),))
    assert ship.main(["--success", "0.5", "--algos", "ceil", "--out", "pol"]) == 2
    assert "is ceil with the top_down teacher, not ceil with the performance teacher" in capsys.readouterr().err


def test_ship_policies_answers_help(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["ship_policies.py", "--help"])
    with pytest.raises(SystemExit) as stop:
        _script("ship_policies").main()
    assert stop.value.code == 0
    assert "usage: experiments/ship_policies.py" in capsys.readouterr().out


def test_an_adaptation_takes_its_policys_network_where_none_is_given():
    """The shipped ceil policy predates the default's shape, activation and J_com head: a ceil run
    adapting from it takes the paper's encoder, ReLU and a shared Q (its TD target with it), the
    rest as given or the preset's; a network field given stays, and ``choose`` refuses it naming
    the field; another learner's run is left as it is (``choose`` refuses the learner)."""
    path = os.path.join(ROOT, "policies", "ceil_performance.npz")
    info = SN.start_info(path, None, None)
    fitted = SN.fit_network(Config(algo="ceil", teacher="performance", budget=500), info)
    assert (fitted.encoder, fitted.activation, fitted.jcom, fitted.jcom_target) == (PAPER_ENCODER, "relu", "shared", "td")
    assert (fitted.budget, fitted.own_episodes, fitted.intention_input) == (500, 0.1, info["intention_input"])
    assert SN.choose(path, fitted, None, None, False)[0] == os.path.abspath(path)
    given = Config(algo="ceil", teacher="performance", encoder=(16, 32, 64, 64))
    kept = SN.fit_network(given, info)
    assert kept.encoder == (16, 32, 64, 64) and kept.activation == "relu"
    with pytest.raises(SN.SnapshotError, match=r"trained with encoder=\(16, 32, 64, 96, 128, 64\).*leave encoder unset"):
        SN.choose(path, kept, None, None, False)
    hil = Config(algo="hil", teacher="performance")
    assert SN.fit_network(hil, info) is hil
