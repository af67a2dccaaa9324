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


def test_learning_throughput_times_each_program_of_a_dispatching_callable_first_as_compile(monkeypatch):
    """``act`` under idle_lanes='skip' runs one of two programs (``act.variant``): the first call
    of each is compile time, every later one run time; a plain callable's first call alone."""
    monkeypatch.syspath_prepend(ROOT)
    module = importlib.import_module("benchmarks.learning_throughput")

    def act(active):
        return sum(active)
    act.variant = lambda active: "all" if all(active) else "some"
    times = {"act": {"compile": 0.0, "run": 0.0}, "update": {"compile": 0.0, "run": 0.0}}
    timed, plain = module.Timed(act, "act", times), module.Timed(lambda x: x, "update", times)
    calls = {"act": [], "update": []}
    real = module.time.perf_counter
    clock = iter(range(1000))
    monkeypatch.setattr(module.time, "perf_counter", lambda: next(clock))  # each call lasts 1 tick
    for mask in ([1, 1], [1, 1], [1, 0], [1, 1], [0, 1], [1, 0]):
        calls["act"].append(timed(mask))
    for x in range(3):
        calls["update"].append(plain(x))
    monkeypatch.setattr(module.time, "perf_counter", real)
    assert calls == {"act": [2, 2, 1, 2, 1, 1], "update": [0, 1, 2]}
    assert times == {"act": {"compile": 2.0, "run": 4.0}, "update": {"compile": 1.0, "run": 2.0}}
