"""The learner and trainer: updates reduce the loss, the target network syncs on schedule, every
algorithm trains for a tiny budget, seeds differ, keys reproduce, sweeps have the right shapes,
nothing retraces, and bad configurations are refused up front."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ceil_jax
from ceil_jax import Config, Values
from ceil_jax import protocol as P
from ceil_jax import training as TR

TINY = dict(n_worlds=4, chunk=8, batch_size=16, replay_capacity=4096, budget=96, eval_every=48, eval_layouts=4, replay_ratio=1.0,
            learning_starts=16)


def trainer(config: Config, lanes: int):
    return TR.make_train(config, lanes)


def tiny(**kw):
    return Config(**(TINY | kw))


def _finite_rows(rows):
    for r in rows:
        for k, v in r.items():
            if k.startswith(("loss_", "rho_")) or k in ("eval_success", "requests", "episodes", "wall_s"):
                assert np.isfinite(v) or (k.startswith("loss_") and r["updates"] == 0), (k, v)


@pytest.mark.parametrize("algo", ["ceil", "ahil", "hil", "fil", "frl"])
def test_every_algorithm_trains_for_a_tiny_budget(algo):
    cfg = tiny(algo=algo)
    run = TR.Run(cfg, jax.random.PRNGKey(0), trainer=trainer(cfg, 1)).run()
    assert run.finished() and int(run.requests()[0]) >= cfg.budget
    assert run.counters["updates"] > 0
    rows = run.rows
    assert [r["lane"] for r in rows] == [0] * len(rows) and len(rows) >= 2
    assert rows[0]["requests"] == 0 and rows[-1]["requests"] >= cfg.budget
    _finite_rows(rows)
    for leaf in jax.tree.leaves(run.learner.params):
        assert np.isfinite(np.asarray(leaf)).all()
    on = TR.LOSS_TERMS[algo]
    last = rows[-1]
    for name, flag in zip(TR.LOSS_NAMES, on):
        if not flag:
            assert last[f"loss_{name}"] == 0.0


def test_seeds_are_different_learners_and_a_key_reproduces_its_run():
    cfg = tiny(seeds=2)
    tr = trainer(cfg, 2)
    a = TR.Run(cfg, jax.random.PRNGKey(1), trainer=tr).run()
    b = TR.Run(cfg, jax.random.PRNGKey(1), trainer=tr).run()
    pa, pb = (jax.tree.leaves(x.learner.params) for x in (a, b))
    assert not np.allclose(np.asarray(pa[0][0]), np.asarray(pa[0][1]))  # two lanes, two learners
    for x, y in zip(pa, pb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    np.testing.assert_equal(strip(a.rows), strip(b.rows))  # NaN-aware
    # no retracing across chunks: each jitted piece compiled once
    assert tr.act._cache_size() == 1 and tr.update._cache_size() == 1


def test_sweep_three_costs_two_seeds_in_one_compiled_program(monkeypatch):
    cfg = tiny(lane_map="vmap")  # six lanes: batched weights compile once instead of six times
    costs = [(0.01, 0.05, 0.2), (0.0, 0.05, 0.2), {"cost_evaluate": 1.0}]
    initial, real_run = {}, TR.Run.run

    def recording_run(self, *args, **kw):
        initial["params"] = jax.tree.map(np.array, self.learner.params)  # a copy: updates donate the buffers
        return real_run(self, *args, **kw)

    monkeypatch.setattr(TR.Run, "run", recording_run)
    # This program is compiled by this test alone, so it is kept out of the session's persistent
    # cache: in two full-suite runs on a fresh clone, serialising its executable for the cache
    # crashed the process (abort / segfault in jax's compilation_cache.put_executable_and_time;
    # not reproduced with test_train.py alone).
    min_time = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1e9)
    try:
        res = ceil_jax.sweep(cfg, costs=costs, seeds=2, key=jax.random.PRNGKey(2))
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", min_time)
    assert res.run.trainer is TR.make_train(cfg.replace(budget=7, target_every=9), 6)  # shared program
    assert res.eval_success.shape[:2] == (3, 2) and res.requests.shape == res.eval_success.shape
    assert res.run.lanes == 6
    assert res.run.trainer.act._cache_size() == 1 and res.run.trainer.update._cache_size() == 1
    rows = res.table
    assert {(r["cost_index"], r["seed"]) for r in rows} == {(c, s) for c in range(3) for s in range(2)}
    assert {r["cost_evaluate"] for r in rows if r["cost_index"] == 2} == {1.0}
    assert {r["cost_correct"] for r in rows if r["cost_index"] == 1} == {0.0}
    assert res.final_success.shape == (3, 2)
    # lane = cost * 2 + seed: seed s starts from the same network under every cost setting
    for leaf in jax.tree.leaves(initial["params"]):
        leaf = np.asarray(leaf)
        for s in (0, 1):
            np.testing.assert_array_equal(leaf[s], leaf[2 + s])
            np.testing.assert_array_equal(leaf[s], leaf[4 + s])
    kernel = np.asarray(initial["params"]["Dense_0"]["kernel"])
    assert not np.array_equal(kernel[0], kernel[1])  # the two seeds differ


def _fixed_batch_learner(algo, lanes=1):
    """A learner whose replay is cut down to its first 16 records (one batch) from real episodes."""
    cfg = tiny(algo=algo, learning_starts=10**9)
    tr = trainer(cfg, lanes)
    run = TR.Run(cfg, jax.random.PRNGKey(3), trainer=tr)
    run.step()  # acting only (learning_starts is never reached)
    assert int(run.learner.replay.size[0]) >= 16
    run.learner = run.learner.replace(replay=run.learner.replay.replace(size=jnp.full(1, 16, jnp.int32)))
    return cfg, tr, run


@pytest.mark.parametrize("algo", ["ceil", "hil"])
def test_updates_on_a_fixed_batch_reduce_the_loss(algo):
    cfg, tr, run = _fixed_batch_learner(algo)
    active = jnp.ones(1, bool)
    learner, values = run.learner, run.values
    first = None
    losses = []
    for _ in range(30):
        learner, terms = tr.update(learner, values.replace(lr=jnp.full(1, 1e-3, jnp.float32)), active)
        losses.append(float(terms[0, -1]))
    first, last = np.mean(losses[:3]), np.mean(losses[-3:])
    assert last < 0.5 * first, losses


def test_target_network_syncs_on_schedule():
    cfg = tiny(target_every=3, learning_starts=1)
    tr = trainer(cfg, 1)
    run = TR.Run(cfg, jax.random.PRNGKey(4), trainer=tr)
    assert run.updates_per_chunk == 2
    same = lambda: all(np.array_equal(np.asarray(a), np.asarray(b))  # noqa: E731
                       for a, b in zip(jax.tree.leaves(run.learner.params), jax.tree.leaves(run.learner.target)))
    run.step()  # 2 updates: target still the initial network
    assert run.counters["updates"] == 2 and not same()
    run.step()  # updates 3 and 4: synced after the 3rd, then one more update
    assert run.counters["updates"] == 4 and not same()
    run.step()  # updates 5 and 6: synced after the 6th
    assert run.counters["updates"] == 6 and same()


@pytest.mark.parametrize("kw, match", [
    (dict(algo="dqn"), "allowed: ceil, ahil, hil, fil, frl"),
    (dict(teacher="oracle"), "allowed: top_down, language, performance"),
    (dict(budget=0), "budget must be a positive integer"),
    (dict(budget=-5), "budget must be a positive integer"),
    (dict(batch_size=512, replay_capacity=256), "larger than the replay"),
    (dict(lane_map="pmap"), "allowed: unroll, vmap"),
    (dict(replay_ratio=float("nan")), "replay_ratio"),
    (dict(kernel_init="orthogonal"), "allowed: lecun_normal, lecun_uniform, he_normal"),
])
def test_bad_configuration_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        Config(**kw)


@pytest.mark.parametrize("kw, match", [
    (dict(cost_wrong=float("nan")), "must be finite"),
    (dict(cost_correct=float("inf")), "must be finite"),
    (dict(cost_evaluate=-1.0), "must be >= 0"),
    (dict(lr=0.0), "lr must be > 0"),
    (dict(eps_talk=1.5), r"\[0, 1\]"),
    (dict(gama=0.9), "unknown values"),
])
def test_bad_values_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        Values.make(**kw)


def test_sweep_refuses_non_finite_costs_before_compiling():
    with pytest.raises(ValueError, match="must be finite"):
        ceil_jax.sweep(tiny(), costs=[(0.01, float("nan"), 0.2)], seeds=1)


def test_kernel_init_reaches_the_network():
    """Config.kernel_init picks the initialiser: the 1024 -> 256 kernel starts with std
    1/sqrt(1024) under lecun_normal (the default) and sqrt(2/1024) under he_normal."""
    for name, std in (("lecun_normal", 1 / 32), ("he_normal", 2 ** 0.5 / 32)):
        cfg = tiny(algo="hil", kernel_init=name)
        tr = TR.make_train(cfg)
        learner = tr.init(TR.Run.lane_keys(jax.random.PRNGKey(0), cfg.seeds), TR.stack_values([cfg.values()] * cfg.seeds))
        kernel = np.asarray(learner.params["Dense_0"]["kernel"])
        assert kernel.shape[-2:] == (1024, 256)
        assert abs(kernel.std() / std - 1) < 0.02, (name, kernel.std())
