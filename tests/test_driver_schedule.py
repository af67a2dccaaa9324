"""The driver's schedule: target copies after every target_every-th update, dormant units
recycled after every redo_every-th, updates per request made (or per micro-step), beta's linear
schedule, and a lane past its budget frozen while the others go on."""

import jax
import numpy as np


from ceil_jax import driver as DR
from train_helpers import tiny, trainer


def test_target_network_syncs_on_schedule():
    cfg = tiny(target_every=3, learning_starts=1, update_unit="micro_step")
    tr = trainer(cfg, 1)
    run = DR.Run(cfg, jax.random.PRNGKey(4), trainer=tr)
    assert run.updates_per_chunk == 2
    same = lambda: all(np.array_equal(np.asarray(a), np.asarray(b))  # noqa: E731
                       for a, b in zip(jax.tree.leaves(run.learner.params), jax.tree.leaves(run.learner.target)))
    run.step()  # 2 updates: target still the initial network
    assert run.counters["updates"] == 2 and not same()
    run.step()  # updates 3 and 4: synced after the 3rd, then one more update
    assert run.counters["updates"] == 4 and not same()
    run.step()  # updates 5 and 6: synced after the 6th
    assert run.counters["updates"] == 6 and same()



def test_a_lane_past_its_budget_writes_nothing_updates_nothing_and_adds_no_stats():
    cfg = tiny(seeds=2, update_unit="micro_step")
    tr = trainer(cfg, 2)
    run = DR.Run(cfg, jax.random.PRNGKey(5), trainer=tr)
    run.step()
    run.step()
    run.counters["done"][1] = True  # lane 1 has spent its budget
    updates = np.asarray(run.learner.updates).copy()
    before = jax.tree.map(np.array, (run.learner.params, run.learner.replay.size, run.learner.proto.requests))
    tot = run.counters["tot_stats"].copy()
    run.step()
    after = (run.learner.params, run.learner.replay.size, run.learner.proto.requests)
    moved = 0
    for a, b in zip(jax.tree.leaves(before[0]), jax.tree.leaves(after[0])):
        np.testing.assert_array_equal(a[1], np.asarray(b)[1])  # frozen parameters
        moved += not np.array_equal(a[0], np.asarray(b)[0])
    assert moved > 0  # lane 0 still learns
    np.testing.assert_array_equal(before[1][1], np.asarray(after[1])[1])  # no records written
    assert int(before[2][1]) == int(np.asarray(after[2])[1])
    np.testing.assert_array_equal(run.counters["tot_stats"][1], tot[1])  # no requests, steps, episodes
    assert (run.counters["tot_stats"][0, [5, 8]] > tot[0, [5, 8]]).all()
    np.testing.assert_array_equal(np.asarray(run.learner.updates) - updates, [run.updates_per_chunk, 0])




def test_beta_schedule_goes_linearly_from_beta_to_beta_end():
    cfg = tiny(beta=1.0, beta_end=0.2, beta_decay=0.5, budget=1000)
    np.testing.assert_allclose(cfg.beta_at([0, 250, 500, 900]), [1.0, 0.6, 0.2, 0.2], rtol=1e-6)
    assert (tiny(preset="paper").beta_at([0, 10**6]) == 0).all()



def test_updates_per_request_follow_the_requests_made():
    """update_unit='request': replay_ratio gradient samples per feedback request of each lane,
    the fraction carried between chunks, so after any number of chunks each lane has made
    exactly floor(ratio * its requests / batch) updates (learning starts with the first record),
    whatever the other lane did; 'micro_step' gives a fixed number per chunk."""
    cfg = tiny(algo="ceil", learning_starts=1, replay_ratio=3.0, update_unit="request", seeds=2)
    values = [cfg.values(), cfg.values(eps_do=1.0)]  # lane 1 executes at every talking decision
    run = DR.Run(cfg, jax.random.PRNGKey(6), values, trainer=trainer(cfg, 2))
    for _ in range(4):
        run.step()
        req = run.requests()
        want = (3.0 * req / cfg.batch_size).astype(int)
        np.testing.assert_array_equal(np.asarray(run.learner.updates), want)
        assert run.counters["updates"] == want.max()
    assert req[0] != req[1]
    micro = DR.Run(cfg.replace(update_unit="micro_step", seeds=1), jax.random.PRNGKey(6), trainer=trainer(cfg, 1))
    micro.step()
    micro.step()
    assert micro.counters["updates"] == 2 * micro.updates_per_chunk == 2 * int(3.0 * 4 * 8 / 16)


def test_a_resumed_runs_first_chunk_counts_as_compiling_not_as_training(tmp_path, monkeypatch):
    """summary.json's requests_per_s (requests / wall_s) was 107 after a resume against 206 for
    the same run uninterrupted: the resumed process's first chunk, which compiles, went into
    wall_s.  The first chunk any process runs counts as compile_s; the chunks after it as wall_s."""
    import time

    from ceil_jax import checkpoint as CK
    cfg = tiny(budget=256)  # (a driver field: the tiny program)
    run = DR.Run(cfg, jax.random.PRNGKey(5), trainer=trainer(cfg, 1))
    run.step()
    run.step()
    CK.save(str(tmp_path / "ck"), run)
    resumed = CK.restore(str(tmp_path / "ck"), DR.Run(cfg, jax.random.PRNGKey(5), trainer=trainer(cfg, 1)))
    assert resumed.counters["chunks"] == 2
    real_act = DR.Run._act

    def slow_act(self):  # every chunk takes 0.5 s more (here the program is compiled already)
        time.sleep(0.5)
        return real_act(self)

    monkeypatch.setattr(DR.Run, "_act", slow_act)
    before = dict(resumed.counters)
    resumed.step()  # the first chunk of this process: compiling
    assert resumed.counters["compile_s"] - before["compile_s"] >= 0.5
    assert resumed.counters["wall_s"] == before["wall_s"]
    resumed.step()  # then training
    assert not resumed.finished() and resumed.counters["chunks"] == 4
    assert resumed.counters["wall_s"] - before["wall_s"] >= 0.5


def test_the_driver_recycles_every_redo_every_updates_of_each_lane():
    config = tiny(seeds=2, redo_every=3, redo_threshold=0.5)  # the seeds test's program, and the recycle
    run = DR.Run(config, jax.random.PRNGKey(0))
    calls = []
    inner = run.trainer.recycle

    def spy(learner, threshold, active):
        calls.append((np.asarray(learner.updates).tolist(), np.asarray(active).tolist(), np.asarray(threshold).tolist()))
        return inner(learner, threshold, active)

    run.trainer = run.trainer._replace(recycle=spy)
    run.run()
    updates = np.asarray(run.learner.updates)
    assert updates.min() >= 3
    # one call at each multiple of 3 of a lane's updates, with that lane active and the threshold given
    for lane in range(2):
        at = [u[lane] for u, a, _ in calls if a[lane]]
        assert at == list(range(3, int(updates[lane]) + 1, 3))
    assert all(t == [0.5, 0.5] for _, _, t in calls)
    total = sum(r["recycled_units"] for r in run.rows)
    assert total > 0  # at half the layer's mean some units of a fresh network are always below
