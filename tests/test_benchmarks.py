"""The benchmarks and probes import from where they live and answer ``--help`` (in-process: no
JAX start-up per script).  What they measure is in the README, from their committed results."""
import importlib
import json
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCHMARKS = ["world_throughput", "protocol_throughput", "train_throughput", "learning_curve", "navigation_probe",
              "learning_throughput", "update_throughput"]
PROBES = ["expert_cloning", "margin_probe", "live_navigation", "margin_breakdown"]


@pytest.mark.parametrize("name", [f"benchmarks.{b}" for b in BENCHMARKS] + [f"benchmarks.probes.{p}" for p in PROBES])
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
    assert callable(importlib.import_module("benchmarks.probes.eval_trace").trace_greedy)


def test_one_results_file_per_benchmark_and_every_line_names_its_run():
    """``results/``: learning_curve/<experiment>/, run/<run>/, and one JSONL file per benchmark
    or probe whose lines carry the ``run`` that produced them."""
    res = os.path.join(ROOT, "benchmarks", "results")
    assert sorted(os.listdir(res)) == ["learning_curve", "learning_throughput.jsonl", "navigation_probe.jsonl", "probes",
                                       "run", "train_throughput.jsonl", "update_throughput.jsonl"]
    assert sorted(os.listdir(os.path.join(res, "probes"))) == sorted(f"{p}.jsonl" for p in PROBES)
    for path in [os.path.join(res, "navigation_probe.jsonl")] + [os.path.join(res, "probes", f"{p}.jsonl")
                                                                 for p in PROBES]:
        lines = [json.loads(line) for line in open(path)]
        assert lines and all(isinstance(x.get("run"), str) and x["run"] for x in lines), path
