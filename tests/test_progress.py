"""What a run says while it runs (ceil_jax.progress): the progress line names what its request
counts are, Ctrl-C is deferred to the end of the chunk in flight, and a sweep whose settings have
made no difference yet is told apart from one whose settings have."""
import os
import signal

import pytest

from ceil_jax import progress as PG
from ceil_jax.config import Config


def test_the_progress_line_says_what_its_request_counts_are():
    """"requests 12-12 / 2,000" (min-max over lanes) was unexplained: one count while the seeds
    agree, else the slowest and fastest seed's, named so, against the budget per seed."""
    p = {"requests": [12, 14], "budget": 2000, "requests_per_s": float("nan"), "eta_s": float("nan"),
         "eval_success": [None, 0.5]}
    line = PG.line(p)
    assert line.startswith("\rrequests 12-14 (slowest-fastest seed) / 2,000 per seed  ? req/s") and \
        "eval success [- 0.50]  ETA ?" in line, line
    assert PG.line(p | {"requests": [12, 12]}).startswith("\rrequests 12 / 2,000 per seed  ")
    assert PG.line(p | {"requests": [12], "eval_success": [None], "requests_per_s": 3.0,
                        "eta_s": 61.0}).startswith("\rrequests 12 / 2,000  3 req/s  eval success [-]  ETA 00:01:01")


def test_ctrl_c_is_deferred_inside_and_a_second_one_raises():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # (as in a process of its own)
    try:
        with PG.Interrupt() as stop:
            assert not stop.asked
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.asked  # no KeyboardInterrupt: the caller stops at its chunk's end
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with PG.Interrupt(processes=2) as stop:  # several processes: left as it is
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
            assert not stop.asked
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_sweep_note_only_where_the_settings_have_made_no_difference():
    nan = float("nan")
    rows = [{"lane": 0, "requests": 64, "x": nan, "y": 0.25, "evaluative_requests": 0, "wall_s": 1.0},
            {"lane": 1, "requests": 64, "x": nan, "y": 0.25 * (1 + 1e-7), "evaluative_requests": 0, "wall_s": 2.0}]
    assert PG.same_so_far(rows, 1)  # NaN alike, float32 rounding alike, wall_s not compared
    assert not PG.same_so_far([rows[0], rows[1] | {"y": 0.3}], 1)
    assert not PG.same_so_far(rows[:1] + [rows[1] | {"requests": 96}], 1)
    cheap, dear = Config(preset="paper").values(cost_evaluate=0.2), Config(preset="paper").values(cost_evaluate=1.0)
    note = PG.no_difference_note(rows, [cheap, dear], 1, "the 2 cost settings", "a larger budget")
    assert note.startswith("note: the 2 cost settings have made no difference yet") and \
        "cost_evaluate enters only through the [do] decisions" in note and note.endswith("to tell them apart")
    other = Config(preset="paper").values(cost_wrong=0.5)
    assert "[do]" not in PG.no_difference_note(rows, [cheap, other], 1, "the 2 cost settings", "a larger budget")
    assert PG.no_difference_note([rows[0], rows[1] | {"y": 0.3}], [cheap, dear], 1, "x", "y") is None
    assert PG.no_difference_note(rows[:1], [cheap], 1, "x", "y") is None  # one setting: nothing to compare
