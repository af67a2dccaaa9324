"""``idle_lanes``: a lane with nothing due (its budget spent, or fewer updates due in a chunk than
another lane) is computed and its result dropped ('compute', every run before session 37) or left
out of the arithmetic ('skip', lax.cond on its flag).  Skipping must change no lane's parameters
and no metric: the two are compared here on runs whose lanes do get out of step."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import Config
from ceil_jax import checkpoint as CK
from ceil_jax import driver as DR
from ceil_jax import run_folder as RF
from ceil_jax.learner import LOSS_NAMES

from train_helpers import tiny


def _run(algo, mode, seeds=3, resume_from=None):
    """A tiny run to its end, with the active masks of its update calls and act chunks
    (``resume_from``: a checkpoint folder it starts from)."""
    run = DR.Run(tiny(algo=algo, seeds=seeds, idle_lanes=mode), jax.random.PRNGKey(0))
    if resume_from is not None:
        CK.restore(resume_from, run)
    tr, masks = run.trainer, {"update": [], "act": []}

    def update(learner, values, active):
        masks["update"].append(np.asarray(active))
        return tr.update(learner, values, active)

    def act(learner, values, eps, beta, active, limit):
        masks["act"].append(np.asarray(active))
        return tr.act(learner, values, eps, beta, active, limit)

    run.trainer = tr._replace(update=update, act=act)
    run.run()
    return run, masks


def _rows(run):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in run.rows]


@pytest.mark.parametrize("algo", ["ceil", "ahil"])  # hil: one request a micro-step, lanes in step
def test_skipping_idle_lanes_changes_no_parameter_and_no_metric(algo, tmp_path):
    """... and (ceil) a run written under 'compute' resumes under 'skip' (CK.RESUME_FREE) to the same end."""
    computed, _ = _run(algo, "compute")
    skipped, masks = _run(algo, "skip")
    _same(computed, skipped)
    if algo == "ceil":  # (one algorithm: the resume is the driver's, whatever the learner)
        half = DR.Run(tiny(algo=algo, seeds=3, idle_lanes="compute"), jax.random.PRNGKey(0))
        half.run(stop_after_chunks=2)
        assert 0 < half.requests().min() and half.requests().max() < 96
        CK.save(str(tmp_path / "ck"), half)
        resumed, _ = _run(algo, "skip", resume_from=str(tmp_path / "ck"))
        _same(computed, resumed)
    # the lanes got out of step: some update call and some act chunk ran with a lane left out
    assert any(0 < m.sum() < m.size for m in masks["update"]), masks["update"]
    assert any(0 < m.sum() < m.size for m in masks["act"]), masks["act"]


def _same(computed, skipped):
    # the same arithmetic: bit for bit at XLA's default flags (research/results/idle_lanes), to
    # float32 rounding at the tests' (optimisation level 0, where the branches compile apart)
    for x, y in zip(jax.tree.leaves((computed.learner.params, computed.learner.opt_state)),
                    jax.tree.leaves((skipped.learner.params, skipped.learner.opt_state))):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=2e-5, atol=1e-6)
    a, b = _rows(computed), _rows(skipped)
    assert len(a) == len(b) > 3
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        counts = {k for k in ra if isinstance(ra[k], int)}  # requests, episodes, steps, levels, ...
        assert len(counts) > 10 and all(ra[k] == rb[k] for k in counts), {k: (ra[k], rb[k]) for k in counts}
        assert {k: rb[k] for k in ra if k not in counts} == pytest.approx(
            {k: ra[k] for k in ra if k not in counts}, rel=2e-5, abs=1e-6, nan_ok=True)


def test_an_update_leaves_an_idle_lane_as_it_was_and_reports_zeros_for_it():
    """One update call with the middle lane idle: under 'skip' its parameters, optimizer state and
    update count stay, its loss terms are 0, and the other lanes get compute's parameters."""
    out = {}
    for mode in ("compute", "skip"):
        run = DR.Run(tiny(algo="ceil", seeds=3, idle_lanes=mode), jax.random.PRNGKey(0))
        for _ in range(3):
            run._act()
        before = jax.tree.map(np.asarray, run.learner.params)
        learner, terms = run.trainer.update(run.learner, run.values, jnp.asarray([True, False, True]))
        out[mode] = before, jax.tree.map(np.asarray, learner.params), np.asarray(terms), np.asarray(learner.updates)
    before, after, terms, updates = out["skip"]
    pairs = list(zip(jax.tree.leaves(before), jax.tree.leaves(after)))
    assert all(np.array_equal(b[1], a[1]) for b, a in pairs)
    moved = [not np.array_equal(b[lane], a[lane]) for b, a in pairs for lane in (0, 2)]
    assert sum(moved) >= 0.8 * len(moved)  # (a head whose records are not in the batch stays)
    assert np.all(terms[1] == 0) and np.all(np.isfinite(terms[[0, 2]])) and terms[0, LOSS_NAMES.index("total")] > 0
    assert updates.tolist() == [1, 0, 1] == out["compute"][3].tolist()
    for s, c in zip(jax.tree.leaves(after), jax.tree.leaves(out["compute"][1])):
        np.testing.assert_allclose(s, c, rtol=2e-5, atol=1e-7)
    np.testing.assert_allclose(terms[[0, 2]], out["compute"][2][[0, 2]], rtol=1e-6)


def test_idle_lanes_is_checked_at_configuration_time_and_old_runs_resume_computing_them():
    with pytest.raises(ValueError, match="unknown idle_lanes 'drop'; allowed: compute, skip"):
        Config(idle_lanes="drop")
    assert Config().idle_lanes == "skip"
    saved = {k: v for k, v in json.loads(json.dumps(CK.config_dict(Config(algo="ceil")))).items() if k != "idle_lanes"}
    assert CK.added_fields(saved)["idle_lanes"] == "compute"
    # such a run resumes under the default, and --resume says so in one line; other fields still count
    assert CK.config_differences(saved, Config(algo="ceil")) == {"idle_lanes": ("compute", "skip")}
    assert CK.config_differences(saved, Config(algo="ceil"), ignore=CK.RESUME_FREE) == {}
    assert RF.free_notes(saved, Config(algo="ceil")) == [
        "note: idle_lanes 'compute' when the run was written, 'skip' from here (it changes no lane's values)"]
    assert RF.free_notes(saved, Config(algo="ceil", idle_lanes="compute", rho_rate=0.05)) == []
    assert CK.config_differences(saved, Config(algo="ceil", rho_rate=0.05), ignore=CK.RESUME_FREE) == {"rho_rate": (0.01, 0.05)}
