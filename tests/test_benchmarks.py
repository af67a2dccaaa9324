"""The benchmarks and the research scripts import from where they live and answer ``--help``
(in-process: no JAX start-up per script).  What they measure is in docs/, from their committed
results."""
import glob
import importlib
import json
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCHMARKS = ["benchmarks." + b for b in ("world_throughput", "protocol_throughput", "train_throughput",
                                          "learning_throughput", "update_throughput")]
RESEARCH = ["research.learning_curve", "research.navigation_probe"] + [
    f"research.probes.{p}" for p in ("expert_cloning", "margin_probe", "live_navigation", "margin_breakdown")]


@pytest.mark.parametrize("name", BENCHMARKS + RESEARCH)
def test_each_script_imports_and_answers_help(name, monkeypatch, capsys):
    monkeypatch.syspath_prepend(ROOT)
    module = importlib.import_module(name)
    monkeypatch.setattr(sys, "argv", [name.rsplit(".", 1)[-1] + ".py", "--help"])
    with pytest.raises(SystemExit) as stop:
        module.main()
    assert stop.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_eval_trace_is_importable_from_the_probes_package(monkeypatch):
    monkeypatch.syspath_prepend(ROOT)
    assert callable(importlib.import_module("research.probes.eval_trace").trace_greedy)


def test_every_committed_measurement_line_names_its_run():
    """The probes' and the navigation probe's JSON lines carry the ``run`` that produced them."""
    paths = [os.path.join(ROOT, "research", "results", "navigation_probe.jsonl")] + sorted(
        glob.glob(os.path.join(ROOT, "research", "results", "probes", "*.jsonl")))
    assert len(paths) >= 2
    for path in paths:
        lines = [json.loads(line) for line in open(path)]
        assert lines and all(isinstance(x.get("run"), str) and x["run"] for x in lines), path
