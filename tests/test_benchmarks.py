"""The benchmarks import from where they live and answer ``--help`` (in-process: no JAX start-up
per script).  What they measure is in docs/performance.md, from their committed results.  The
research scripts' tests are in research/tests/."""
import importlib
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCHMARKS = ["benchmarks." + b for b in ("world_throughput", "protocol_throughput", "train_throughput",
                                          "learning_throughput", "update_throughput", "idle_lanes")]


@pytest.mark.parametrize("name", BENCHMARKS)
def test_each_script_imports_and_answers_help(name, monkeypatch, capsys):
    monkeypatch.syspath_prepend(ROOT)
    module = importlib.import_module(name)
    monkeypatch.setattr(sys, "argv", [name.rsplit(".", 1)[-1] + ".py", "--help"])
    with pytest.raises(SystemExit) as stop:
        module.main()
    assert stop.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_idle_lanes_refuses_a_single_lane_before_starting_jax(monkeypatch):
    monkeypatch.syspath_prepend(ROOT)
    module = importlib.import_module("benchmarks.idle_lanes")
    with pytest.raises(SystemExit, match="--lanes 1: at least 2"):
        module.main(["--lanes", "1"])
