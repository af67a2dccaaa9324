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
    assert int(rb.pos[0]) == 3 and int(rb.size[0]) == 3
    np.testing.assert_array_equal(np.asarray(rb.records.decision)[:3], [0, 2, 3])
    rb = RB.insert(rb, recs([T, T, T, T], 10))  # tags 10..13 land in slots 3, 4, 0, 1
    assert int(rb.pos[0]) == 2 and int(rb.size[0]) == 5
    np.testing.assert_array_equal(np.asarray(rb.records.decision)[:5], [12, 13, 3, 10, 11])


def test_batch_larger_than_the_ring_keeps_its_newest_records():
    rb = RB.init(3, outcomes=4)
    rb = RB.insert(rb, recs([T] * 7, 0))
    assert int(rb.size[0]) == 3
    assert sorted(np.asarray(rb.records.decision)[:3].tolist()) == [4, 5, 6]


def test_self_imitation_weight_follows_the_outcome_and_is_zero_while_pending():
    rb = RB.init((8, 8, 2), outcomes=4)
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
    # sampling (uniform over the whole replay) returns the weight of each sampled record: 0 for
    # the forgotten 7 and the failed 9
    r, w = RB.sample(rb, jax.random.PRNGKey(0), 64)
    ids = np.asarray(r.exec_id)
    assert set(ids.tolist()) <= {7, 9}
    np.testing.assert_array_equal(np.asarray(w), np.zeros(64))
    # records of the known, successful execution 11 are sampled with its score 1, those of an
    # execution ending with a fractional score with that score
    rb = RB.insert(rb, recs([X, X, X, X], 0, exec_ids=[11, 11, 12, 12]), jnp.asarray([12]), jnp.asarray([0.25]),
                   jnp.asarray([True]))
    r, w = RB.sample(rb, jax.random.PRNGKey(1), 256)
    ids, w = np.asarray(r.exec_id), np.asarray(w)
    assert {7, 9, 11, 12} <= set(ids.tolist())
    np.testing.assert_array_equal(w, np.select([ids == 11, ids == 12], [1.0, 0.25], 0.0))


def test_sampling_is_uniform_over_the_filled_part():
    rb = RB.init(100, outcomes=4)
    rb = RB.insert(rb, recs([T] * 10, 0))
    r, _ = RB.sample(rb, jax.random.PRNGKey(1), 20000)
    counts = np.bincount(np.asarray(r.decision), minlength=100)
    assert counts[10:].sum() == 0
    assert np.abs(counts[:10] / 20000 - 0.1).max() < 0.015  # ~5 standard errors


def test_memory_report_is_what_a_replay_allocates():
    """replay.nbytes (the 378 MiB a learner's 1M records take, docs/design.md) against the bytes
    of an allocated replay's arrays: equal but for the rings' cursors (a few hundred bytes)."""
    per = RB.bytes_per_record()
    assert 250 <= per <= 400
    assert RB.nbytes(1_000_000) == 1_000_000 * per + 8 * 1_000_000 + 8 * 1_000_000  # outcome and episode rings
    for capacity, outcomes in ((1000, 1000), (1000, 100), (4096, 512)):
        held = sum(x.nbytes for x in jax.tree.leaves(RB.init(capacity, outcomes=outcomes)))
        assert 0 <= held - RB.nbytes(capacity, outcomes) < 1024, (capacity, outcomes)


def test_stored_labels_match_the_oracle_recomputed_from_the_stored_compact_state():
    """The records a talking hil learner writes pair each state with its own label: for every
    labelled record, recomputing the top-down teacher's answer from the stored compact state
    (cells, agent, inventory) and intention alone gives the stored label (chain[0] when the chain
    is not empty, else a* or [done]) and the stored accepted set; rebuilt planes put the agent where
    the stored state says."""
    import functools

    from ceil_jax import Config
    from ceil_jax import oracle as O
    from ceil_jax import scripted as POL
    from ceil_jax import protocol as P
    from ceil_jax import world as W

    cfg = Config(algo="hil", n_worlds=16, bank_size=64)
    proto = P.make(cfg)
    rnd, talker = POL.random_policy(), POL.oracle_talker()

    def mixed(params, key, conv, legal):  # the oracle talker, with a random legal decision half of the time
        k1, k2, k3 = jax.random.split(key, 3)
        u_r, g = rnd(params, k1, conv, legal)
        u_t, _ = talker(params, k2, conv, legal)
        return jnp.where(jax.random.uniform(k3, u_r.shape) < 0.5, u_r, u_t), g

    roll = jax.jit(functools.partial(P.rollout, proto, mixed, None), static_argnums=(3,))
    ps, rep = proto.init(jax.random.PRNGKey(3)), RB.init(8192)
    for k in jax.random.split(jax.random.PRNGKey(4), 3):
        ps, em = roll(ps, k, cfg.values(), 96)
        rep = RB.insert_emission(rep, em)
    r = jax.tree.map(lambda x: np.asarray(x[:int(rep.size[0])]), rep.records)  # the transition segment
    lab = (r.kind == RB.TRANSITION) & r.has_label
    assert lab.sum() > 1000
    r = jax.tree.map(lambda x: x[lab], r)
    # the instance's base count is not stored; where the intention's product count is 0 the
    # instance is unsatisfied whatever its base, so the teacher's answer is exact from the record
    from ceil_jax import tasks as T
    fresh = r.inventory[np.arange(len(r.kind)), T.PRODUCT[r.intention]] == 0
    states = jax.vmap(lambda c, a, inv: W.WorldState(cells=c, agent=a, inventory=inv, task=jnp.int32(0),
                                                     steps=jnp.int32(0)))
    ws = states(jnp.asarray(r.cells), jnp.asarray(r.agent, jnp.int32), jnp.asarray(r.inventory))
    chain, length, a_star, sat = jax.vmap(O.valid_chain, in_axes=(0, 0, None))(ws, jnp.asarray(r.intention), 0)
    chain, length, a_star, sat = map(np.asarray, (chain, length, a_star, sat))
    expect = np.where(sat, P.DONE, np.where(length > 0, chain[:, 0], P.PRIM0 + a_star))
    u = r.decision
    correct = np.where(sat, u == P.DONE, (chain == u[:, None]).any(axis=1) | (u == P.PRIM0 + a_star))
    room = fresh & r.legal[:, :T.N_TASKS].any(axis=1)  # on a full stack the teacher answers a*: left out
    # a decision the oracle calls correct is its own label; a wrong one gets the top-down answer
    assert (room & correct).sum() > 300 and (room & ~correct).sum() > 300
    np.testing.assert_array_equal(r.label[room & correct], u[room & correct])
    ok = room & ~correct
    np.testing.assert_array_equal(r.label[ok], expect[ok])
    prim = ok & (r.label >= P.PRIM0) & (r.label < P.DO)
    assert prim.sum() > 100
    # the stored accepted set is what the teacher accepts (SPEC 4 step 3): [done] alone where the
    # intention is satisfied, else the valid chain and a*; the decision taken is in it iff correct
    dec = np.arange(P.N_DECISIONS)
    accept = np.where(sat[:, None], dec[None] == P.DONE,
                      (chain[:, :, None] == dec[None, None]).any(1) | (dec[None] == (P.PRIM0 + a_star)[:, None]))
    np.testing.assert_array_equal(r.accept[fresh], accept[fresh])
    np.testing.assert_array_equal(r.accept[np.arange(len(u)), u][fresh], correct[fresh])
    assert (r.accept[fresh].sum(1) >= 2).sum() > 100  # states with several correct decisions are checked too
    grid = np.asarray(jax.vmap(W.planes)(jnp.asarray(r.cells), jnp.asarray(r.agent, jnp.int32)))
    assert (grid[..., 0].reshape(len(r.kind), -1).sum(1) == 1).all()
    np.testing.assert_array_equal(grid[np.arange(len(r.kind)), r.agent[:, 0], r.agent[:, 1], 0], 1)


def test_each_kind_has_its_own_ring():
    rb = RB.init((3, 2, 2), outcomes=4)
    O = RB.OUTCOME
    rb = RB.insert(rb, recs([T, X, O, T, X, X, T, T], 0))
    np.testing.assert_array_equal(np.asarray(rb.size), [3, 2, 1])
    np.testing.assert_array_equal(np.asarray(rb.pos), [1, 1, 1])
    dec, kind = np.asarray(rb.records.decision), np.asarray(rb.records.kind)
    # transitions 0, 3, 6, 7 in a ring of 3: 7 overwrote 0; exec 1, 4, 5 in a ring of 2: 5 overwrote 1
    np.testing.assert_array_equal(dec[:3], [7, 3, 6])
    np.testing.assert_array_equal(dec[3:5], [5, 4])
    assert dec[5] == 2 and kind[6] == RB.EMPTY
    assert (kind[:3] == T).all() and (kind[3:5] == X).all() and kind[5] == O
    assert int(RB.total(rb)) == 6


def test_fixed_batch_shares_hold_in_every_batch():
    """With shares (0.5, 0.25, 0.25) a batch of 128 holds exactly 64 transitions, 32 execution
    records and 32 outcomes, however rare a kind is in the replay; uniform sampling instead
    follows the stored proportions (here 1000 : 100 : 10)."""
    O = RB.OUTCOME
    rb = RB.init((2000, 200, 20), outcomes=16)
    rb = RB.insert(rb, recs([T] * 1000 + [X] * 100 + [O] * 10, 0))
    for k in range(5):
        r, _ = RB.sample(rb, jax.random.PRNGKey(k), 128, shares=(0.5, 0.25, 0.25))
        kinds = np.asarray(r.kind)
        assert [(kinds == x).sum() for x in (T, X, O)] == [64, 32, 32]
        tags = np.asarray(r.decision)
        assert (tags[kinds == T] < 1000).all() and ((tags[kinds == O] >= 1100) & (tags[kinds == O] < 1110)).all()
    r, _ = RB.sample(rb, jax.random.PRNGKey(9), 111_000)
    counts = np.array([(np.asarray(r.kind) == x).sum() for x in (T, X, O)]) / 111_000
    np.testing.assert_allclose(counts, [1000 / 1110, 100 / 1110, 10 / 1110], atol=0.004)
    assert RB.share_counts(128, (0.5, 0.25, 0.25)) == (64, 32, 32)
    assert RB.share_counts(10, (1 / 3, 1 / 3, 1 / 3)) == (4, 3, 3) and sum(RB.share_counts(7, (0.6, 0.3, 0.1))) == 7


def test_a_kind_with_no_records_yet_gives_empty_records():
    rb = RB.init((100, 10, 10), outcomes=4)
    rb = RB.insert(rb, recs([T] * 5, 0))
    r, _ = RB.sample(rb, jax.random.PRNGKey(0), 16, shares=(0.5, 0.25, 0.25))
    kinds = np.asarray(r.kind)
    assert (kinds[:8] == T).all() and (kinds[8:] == RB.EMPTY).all()


def test_outcome_weight_is_the_score_once_known():
    """Sampled EXEC records carry their execution's score as weight: 1 for a satisfied
    execution, 0 for a failed one, 0 while pending."""
    rb = RB.init((4, 16, 4), outcomes=8)
    rb = RB.insert(rb, recs([X] * 6, 0, exec_ids=[1, 1, 2, 2, 3, 3]), jnp.asarray([1, 2]), jnp.asarray([1.0, 0.0]),
                   jnp.asarray([True, True]))
    r, w = RB.sample(rb, jax.random.PRNGKey(3), 300, shares=(0.0, 1.0, 0.0))
    ids, w = np.asarray(r.exec_id), np.asarray(w)
    assert set(ids.tolist()) == {1, 2, 3}
    np.testing.assert_array_equal(w, np.where(ids == 1, 1.0, 0.0))


def _walled(n):
    """n records on a floor with the outer wall and water at (3, 4); a tree at (2, 2) of record 3."""
    from ceil_jax import rules as R
    cells = np.zeros((n, R.SIZE, R.SIZE), np.uint8)
    cells[:, 0, :] = cells[:, -1, :] = cells[:, :, 0] = cells[:, :, -1] = R.BLOCK
    cells[:, 3, 4] = R.WATER
    return cells


def test_changes_nothing_by_hand():
    """EXEC primitives that change nothing: UP and LEFT into the wall, RIGHT into water, PICKUP
    and USE_1 on an empty cell, USE_1 on the workspace without its ingredients.  DOWN onto floor,
    UP onto floor, PICKUP on a tree, USE_1 on the workspace with stone and stick (a stone pickaxe:
    only the inventory changes), a push of a task, [do], and a TRANSITION's move into the wall are
    not (the last is not an EXEC record)."""
    from ceil_jax import rules as R
    from ceil_jax.decisions import DO, PRIM0
    a = {name: PRIM0 + i for i, name in enumerate(R.ACTIONS)}
    rows = [(X, (1, 1), a["UP"], True), (X, (1, 1), a["DOWN"], False), (X, (2, 2), a["PICKUP"], True),
            (X, (2, 2), a["PICKUP"], False), (T, (1, 1), a["UP"], False), (X, (1, 1), 3, False),
            (X, (1, 1), a["LEFT"], True), (X, (2, 1), a["UP"], False), (X, (3, 3), a["RIGHT"], True),
            (X, (1, 1), DO, False), (X, (4, 4), a["USE_1"], True), (X, (3, 3), a["DOWN"], False),
            (X, (5, 5), a["USE_1"], True), (X, (5, 5), a["USE_1"], False)]
    cells = _walled(len(rows))
    cells[3, 2, 2] = R.OBJECT_ID["tree"]
    cells[12:, 5, 5] = R.OBJECT_ID["workspace"]
    inventory = np.zeros((len(rows), R.N_ITEMS), np.uint8)
    inventory[13, [R.ITEM_ID["stone"], R.ITEM_ID["stick"]]] = 1
    r = RB._zeros(len(rows)).replace(kind=jnp.asarray([k for k, *_ in rows], jnp.uint8), cells=jnp.asarray(cells),
                                     inventory=jnp.asarray(inventory),
                                     agent=jnp.asarray([p for _, p, *_ in rows], jnp.uint8),
                                     decision=jnp.asarray([d for *_, d, _ in rows], jnp.int32))
    want = [w for *_, w in rows]
    assert np.asarray(RB.changes_nothing(r)).tolist() == want
    two = jax.tree.map(lambda x: x.reshape((2, 7) + x.shape[1:]), r)  # any leading shape
    assert np.asarray(RB.changes_nothing(two)).reshape(-1).tolist() == want
    # sampling with drop_noops: those records weigh 0, the others their execution's score
    rb = RB.insert(RB.init((16, 32, 16), outcomes=8), r.replace(exec_id=jnp.full(len(rows), 5, jnp.int32)),
                   jnp.asarray([5]), jnp.asarray([0.5]), jnp.asarray([True]))
    for drop in (False, True):
        got, w = RB.sample(rb, jax.random.PRNGKey(0), 256, drop_noops=drop)
        noop = np.asarray(RB.changes_nothing(got))
        assert noop.any() and (~noop).any()
        np.testing.assert_array_equal(np.asarray(w), np.where(noop & drop, 0.0, 0.5))


def test_returns_from_each_decision_once_its_episode_ends_and_none_once_forgotten():
    """``returns``: episode 4's three transitions (rewards -0.01, -0.05, -0.2, the last terminal,
    gamma 0.5) give -0.01 - 0.025 - 0.05, -0.05 - 0.1 and -0.2 once the terminal one is
    inserted, NaN before; episode 6 takes slot 6 % 2 = 0 of the episode ring: 4 is forgotten."""
    def ep(ids, rewards, terminal, before, disc):
        r = recs([T] * len(ids), 0)
        return r.replace(episode_id=jnp.asarray(ids, jnp.int32), reward=jnp.asarray(rewards, jnp.float32),
                         terminal=jnp.asarray(terminal), return_before=jnp.asarray(before, jnp.float32),
                         discount=jnp.asarray(disc, jnp.float32))
    rb = RB.init((8, 1, 1))
    assert rb.episode_id.shape == (8,)
    rb = RB.Replay(records=rb.records, pos=rb.pos, size=rb.size, outcome_id=rb.outcome_id,
                   outcome_score=rb.outcome_score, episode_id=jnp.full(2, -1, jnp.int32),
                   episode_return=jnp.zeros(2, jnp.float32), seg=rb.seg)  # a 2-slot episode ring
    rb = RB.insert(rb, ep([4, 4], [-0.01, -0.05], [False, False], [0.0, -0.01], [1.0, 0.5]))
    held = jax.tree.map(lambda a: a[:2], rb.records)
    assert np.isnan(np.asarray(RB.returns(rb, held))).all()  # the episode still runs
    rb = RB.insert(rb, ep([4], [-0.2], [True], [-0.01 - 0.025], [0.25]))
    held = jax.tree.map(lambda a: a[:3], rb.records)
    np.testing.assert_allclose(np.asarray(RB.returns(rb, held)), [-0.085, -0.15, -0.2], rtol=1e-5)
    # sampling fills in ``ret``; other kinds and unknown returns stay NaN
    got, _ = RB.sample(rb, jax.random.PRNGKey(0), 64)
    np.testing.assert_allclose(np.sort(np.unique(np.asarray(got.ret))), [-0.2, -0.15, -0.085], rtol=1e-5)
    rb = RB.insert(rb, ep([6], [-0.01], [True], [0.0], [1.0]))  # episode 6 ends: slot 0 again
    held = jax.tree.map(lambda a: a[:4], rb.records)
    np.testing.assert_allclose(np.asarray(RB.returns(rb, held)), [np.nan, np.nan, np.nan, -0.01], rtol=1e-5)
    # EXEC and OUTCOME records never have one, whatever their fields hold
    other = recs([X, RB.OUTCOME], 0).replace(episode_id=jnp.asarray([6, 6], jnp.int32))
    assert np.isnan(np.asarray(RB.returns(rb, other))).all()
