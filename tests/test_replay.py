"""The on-device replay: ring wrap-around, the outcome ring and self-imitation weights."""
import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import replay as RB


def recs(kinds, tag_start, exec_ids=None):
    """Records whose ``decision`` field tags their insertion order."""
    n = len(kinds)
    r = RB._zeros(n)
    return r.replace(kind=jnp.asarray(kinds, jnp.uint8), decision=jnp.arange(tag_start, tag_start + n, dtype=jnp.int32),
                     exec_id=jnp.asarray(exec_ids if exec_ids is not None else [0] * n, jnp.int32))


T, X, E = RB.TRANSITION, RB.EXEC, RB.EMPTY


def test_ring_wraps_around_in_order_and_skips_empty_records():
    rb = RB.init(5, outcomes=4)
    rb = RB.insert(rb, recs([T, E, T, T], 0))  # tags 0, 2, 3 land in slots 0, 1, 2
    assert int(rb.pos) == 3 and int(rb.size) == 3
    np.testing.assert_array_equal(np.asarray(rb.records.decision)[:3], [0, 2, 3])
    rb = RB.insert(rb, recs([T, T, T, T], 10))  # tags 10..13 land in slots 3, 4, 0, 1
    assert int(rb.pos) == 2 and int(rb.size) == 5
    np.testing.assert_array_equal(np.asarray(rb.records.decision), [12, 13, 3, 10, 11])


def test_batch_larger_than_the_ring_keeps_its_newest_records():
    rb = RB.init(3, outcomes=4)
    rb = RB.insert(rb, recs([T] * 7, 0))
    assert int(rb.size) == 3
    assert sorted(np.asarray(rb.records.decision).tolist()) == [4, 5, 6]


def test_self_imitation_weight_follows_the_outcome_and_is_zero_while_pending():
    rb = RB.init(8, outcomes=4)
    rb = RB.insert(rb, recs([X, X, X], 0, exec_ids=[7, 7, 9]))
    np.testing.assert_array_equal(np.asarray(RB.exec_weight(rb, jnp.asarray([7, 9]))), [0.0, 0.0])
    # execution 7 ends with score 1, execution 9 with score 0
    rb = RB.insert(rb, recs([E], 0), jnp.asarray([7, 9]), jnp.asarray([1.0, 0.0]), jnp.asarray([True, True]))
    np.testing.assert_array_equal(np.asarray(RB.exec_weight(rb, jnp.asarray([7, 9]))), [1.0, 0.0])
    # an invalid outcome row writes nothing
    rb = RB.insert(rb, recs([E], 0), jnp.asarray([5]), jnp.asarray([1.0]), jnp.asarray([False]))
    assert float(RB.exec_weight(rb, jnp.asarray(5))) == 0.0
    # execution 11 takes slot 11 % 4 = 3, the slot of 7: 7 is forgotten (weight 0), 11 known
    rb = RB.insert(rb, recs([E], 0), jnp.asarray([11]), jnp.asarray([1.0]), jnp.asarray([True]))
    np.testing.assert_array_equal(np.asarray(RB.exec_weight(rb, jnp.asarray([7, 11, 9]))), [0.0, 1.0, 0.0])
    # sampling returns the weight of each sampled record
    r, w = RB.sample(rb, jax.random.PRNGKey(0), 64)
    ids = np.asarray(r.exec_id)
    assert set(ids.tolist()) <= {7, 9}
    np.testing.assert_array_equal(np.asarray(w), np.zeros(64))


def test_sampling_is_uniform_over_the_filled_part():
    rb = RB.init(100, outcomes=4)
    rb = RB.insert(rb, recs([T] * 10, 0))
    r, _ = RB.sample(rb, jax.random.PRNGKey(1), 20000)
    counts = np.bincount(np.asarray(r.decision), minlength=100)
    assert counts[10:].sum() == 0
    assert np.abs(counts[:10] / 20000 - 0.1).max() < 0.015  # ~5 standard errors


def test_memory_report():
    per = RB.bytes_per_record()
    assert 250 <= per <= 400
    assert RB.nbytes(1_000_000) == 1_000_000 * per + 8 * 1_000_000
