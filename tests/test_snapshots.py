"""ceil_jax.snapshots as experiments/ship_policies.py uses it: shipping the snapshot closest to a
common success, on hand-written run folders."""
import importlib.util
import json
import os
import sys

import numpy as np
import pytest

from ceil_jax import Config
from ceil_jax import snapshots as SN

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
