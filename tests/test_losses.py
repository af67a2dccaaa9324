"""Loss terms on hand-made Q-values and masks (SPEC 6)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import algorithms as A
from ceil_jax import losses as L
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import learner as LR
from ceil_jax.config import Config


def q_row(values):
    q = np.zeros(P.N_DECISIONS, np.float32)
    for i, v in values.items():
        q[i] = v
    return q


def mask(*idx):
    m = np.zeros(P.N_DECISIONS, bool)
    m[list(idx)] = True
    return m


def test_td_error_by_hand():
    q = jnp.asarray([q_row({3: 1.5}), q_row({3: 1.5}), q_row({4: -0.2})])
    q_next = jnp.asarray([q_row({0: 2.0, 1: 5.0, 2: 1.0})] * 3)
    legal = jnp.asarray([mask(0, 2), mask(0, 1, 2), mask(0, 1)])  # 1 (5.0) is illegal in the first
    term = jnp.asarray([False, True, False])
    err = L.td_errors(q, jnp.asarray([3, 3, 4]), jnp.asarray([-0.01, -0.05, -0.2]), q_next, legal, term, 0.9)
    expected = [(1.5 - (-0.01 + 0.9 * 2.0)) ** 2, (1.5 - (-0.05)) ** 2, (-0.2 - (-0.2 + 0.9 * 5.0)) ** 2]
    np.testing.assert_allclose(np.asarray(err), expected, rtol=1e-6)


def test_td_without_legal_next_decisions_does_not_bootstrap():
    err = L.td_errors(jnp.asarray([q_row({0: 1.0})]), jnp.asarray([0]), jnp.asarray([0.5]),
                      jnp.asarray([q_row({0: 100.0})]), jnp.asarray([mask()]), jnp.asarray([False]), 0.99)
    np.testing.assert_allclose(np.asarray(err), [0.25])


def test_margin_by_hand_and_do_is_no_competitor():
    # label 5 (Q 1.0); competitors among the legal ones: 7 (Q 1.5); [do] has Q 9 but is excluded
    q = jnp.asarray([q_row({5: 1.0, 7: 1.5, P.DO: 9.0, 8: 7.0})])
    legal = jnp.asarray([mask(5, 7, P.DO)])  # 8 is not legal
    m = L.margins(q, jnp.asarray([5]), legal, 0.8)
    np.testing.assert_allclose(np.asarray(m), [0.8 + 1.5 - 1.0])
    # separated by more than the margin: zero
    q2 = jnp.asarray([q_row({5: 3.0, 7: 1.5, P.DO: 9.0})])
    np.testing.assert_allclose(np.asarray(L.margins(q2, jnp.asarray([5]), legal, 0.8)), [0.0])


def test_margin_with_label_outside_mask_and_no_competitor():
    q = jnp.asarray([q_row({2: -1.0, 3: 0.5}), q_row({2: 4.0})])
    legal = jnp.asarray([mask(3), mask(2, P.DO)])
    m = L.margins(q, jnp.asarray([2, 2]), legal, 0.8)
    # first: label 2 is not legal (an unknown task the teacher taught), competitor 3: 0.8 + 0.5 + 1
    # second: the only other legal decision is [do]: no competitor, no loss
    np.testing.assert_allclose(np.asarray(m), [2.3, 0.0], rtol=1e-6)


def test_bce_by_hand():
    out = L.bce(jnp.asarray([0.0, 0.0, 2.0, -3.0]), jnp.asarray([1.0, 0.0, 1.0, 0.0]))
    expected = [np.log(2), np.log(2), np.log1p(np.exp(-2.0)), np.log1p(np.exp(-3.0))]
    np.testing.assert_allclose(np.asarray(out), expected, rtol=1e-6)


def test_masked_mean_ignores_masked_out_records():
    x = jnp.asarray([1.0, 3.0, 1000.0, jnp.nan])
    np.testing.assert_allclose(float(L.masked_mean(x, jnp.asarray([True, True, False, False]))), 2.0)
    assert float(L.masked_mean(x, jnp.zeros(4, bool))) == 0.0


@pytest.mark.parametrize("algo", ["ceil", "ahil", "hil", "fil", "frl"])
def test_lane_losses_mask_terms_by_record_kind_and_algorithm(algo):
    """The fused loss of one batch: changing a record that a term does not apply to leaves that
    term unchanged; terms an algorithm does not train are exactly zero."""
    tr_terms = A.ALGORITHMS[algo].terms
    n = 4
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.normal(size=(n, P.N_DECISIONS)), jnp.float32)
    q_next = jnp.asarray(rng.normal(size=(n, P.N_DECISIONS)), jnp.float32)
    logit = jnp.asarray([0.3, -1.0, 2.0, 0.5], jnp.float32)
    recs = RB._zeros(n).replace(
        kind=jnp.asarray([RB.TRANSITION, RB.TRANSITION, RB.EXEC, RB.OUTCOME], jnp.uint8),
        legal=jnp.ones((n, P.N_DECISIONS), bool), next_legal=jnp.ones((n, P.N_DECISIONS), bool),
        decision=jnp.asarray([1, 2, 3, P.DO]), label=jnp.asarray([4, 5, 0, 0]),
        has_label=jnp.asarray([True, False, False, False]), reward=jnp.asarray([-0.01, -0.05, 0, 0]),
        score=jnp.asarray([0, 0, 0, 1.0]))
    weight = jnp.asarray([0, 0, 1.0, 0])
    values = Config(algo=algo).values()
    fn = _lane_losses(algo)
    base = np.asarray(fn(q, logit, q_next, recs, weight, values))
    for i, on in enumerate(tr_terms):
        if not on:
            assert base[i] == 0.0
    w = np.asarray([values.td_weight, 1.0, values.si_weight, values.success_weight], np.float32)
    assert base[4] == pytest.approx((w * base[:4]).sum(), rel=1e-6)  # the preset's weights (ceil: TD 0.1)
    # hand values of the terms that are on
    if tr_terms.margin:
        assert base[1] == pytest.approx(float(L.margins(q[:1], recs.label[:1], recs.legal[:1], 0.8)[0]), rel=1e-6)
    if tr_terms.success:
        assert base[3] == pytest.approx(float(L.bce(logit[3:], jnp.asarray([1.0]))[0]), rel=1e-6)
    if tr_terms.self_imitation:
        assert base[2] == pytest.approx(float(L.margins(q[2:3], recs.decision[2:3], recs.legal[2:3], 0.8)[0]), rel=1e-6)
        # a pending execution (weight 0) contributes nothing
        zero = np.asarray(fn(q, logit, q_next, recs, jnp.zeros(n), values))
        assert zero[2] == 0.0
    # the OUTCOME record's Q-values do not touch TD or margin
    q_changed = q.at[3].set(100.0)
    changed = np.asarray(fn(q_changed, logit, q_next, recs, weight, values))
    np.testing.assert_allclose(changed[:2], base[:2], rtol=1e-6)


def _lane_losses(algo):
    return LR.lane_losses_for(A.ALGORITHMS[algo].terms)


def test_cross_entropy_by_hand():
    """Softmax cross-entropy over the legal decisions other than [do]: with legal {0, 1, [do]} and
    Q = (1, 2, ..., [do] = 50), the loss of label 0 is log(e^1 + e^2) - 1."""
    q = jnp.zeros((2, P.N_DECISIONS)).at[:, 0].set(1.0).at[:, 1].set(2.0).at[:, P.DO].set(50.0)
    legal = jnp.zeros((2, P.N_DECISIONS), bool).at[:, [0, 1, P.DO]].set(True)
    out = np.asarray(L.cross_entropy(q, jnp.asarray([0, 1]), legal))
    np.testing.assert_allclose(out, [np.log(np.e + np.e ** 2) - 1, np.log(np.e + np.e ** 2) - 2], rtol=1e-6)


def _two_transitions(corrected):
    n = 2
    recs = RB._zeros(n).replace(
        kind=jnp.full(n, RB.TRANSITION, jnp.uint8), legal=jnp.ones((n, P.N_DECISIONS), bool),
        next_legal=jnp.ones((n, P.N_DECISIONS), bool), decision=jnp.asarray([1, 2]), label=jnp.asarray([3, 4]),
        has_label=jnp.ones(n, bool), reward=jnp.asarray([-0.01, -0.05]), terminal=jnp.ones(n, bool),
        corrected=jnp.asarray(corrected))
    q = jnp.zeros((n, P.N_DECISIONS)).at[0, 1].set(1.0).at[1, 2].set(3.0)
    return q, recs


def test_corrected_decisions_stay_out_of_td_but_keep_their_margin():
    """td_corrected=False: a corrected decision's TD error is left out (record 1 here, whose
    squared error is (3 + 0.05)^2), its margin is kept; td_weight scales TD in the total."""
    q, recs = _two_transitions([False, True])
    values = Config(algo="ceil").values()
    z = jnp.zeros((2, P.N_DECISIONS))
    both = np.asarray(LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, td_corrected=True)(q, jnp.zeros(2), z, recs,
                                                                                 jnp.zeros(2), values))
    kept = np.asarray(LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, td_corrected=False)(q, jnp.zeros(2), z, recs,
                                                                                  jnp.zeros(2), values))
    assert both[0] == pytest.approx(((1 + 0.01) ** 2 + (3 + 0.05) ** 2) / 2, rel=1e-5)
    assert kept[0] == pytest.approx((1 + 0.01) ** 2, rel=1e-5)
    assert kept[1] == both[1] > 0  # the margin sees both records
    half = np.asarray(LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, td_corrected=False)(
        q, jnp.zeros(2), z, recs, jnp.zeros(2), values.replace(td_weight=jnp.float32(0.5))))
    assert half[4] == pytest.approx(0.5 * kept[0] + kept[1] + kept[2] + kept[3], rel=1e-6)


def test_hil_with_cross_entropy_uses_it_as_its_imitation_term():
    q, recs = _two_transitions([False, False])
    values = Config(algo="hil").values()
    z = jnp.zeros((2, P.N_DECISIONS))
    out = np.asarray(LR.lane_losses_for(A.ALGORITHMS["hil"].terms, imitation_loss="ce")(q, jnp.zeros(2), z, recs,
                                                                                  jnp.zeros(2), values))
    expect = np.mean(np.asarray(L.cross_entropy(q, recs.label, recs.legal)))
    assert out[1] == pytest.approx(expect, rel=1e-6) and out[0] == 0.0


def test_margin_over_wrong_decisions_only_by_hand():
    """With the accepted set, other correct decisions are no competitors: label 5 (Q 1.0) against
    a correct 6 (Q 4.0) and a wrong 7 (Q 1.5) costs 0.8 + 1.5 - 1.0 = 1.3 (against all: 0.8 + 4 - 1
    = 3.8); where every other legal decision is correct there is no competitor and no loss."""
    q = jnp.asarray([q_row({5: 1.0, 6: 4.0, 7: 1.5}), q_row({5: 1.0, 6: 4.0, 7: 1.5})])
    legal = jnp.asarray([mask(5, 6, 7, P.DO), mask(5, 6, P.DO)])
    accept = jnp.asarray([mask(5, 6), mask(5, 6)])
    np.testing.assert_allclose(np.asarray(L.margins(q, jnp.asarray([5, 5]), legal, 0.8)), [3.8, 3.8], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(L.margins(q, jnp.asarray([5, 5]), legal, 0.8, accept)), [1.3, 0.0],
                               rtol=1e-6)
    # cross-entropy: the support is the label and the wrong legal decisions
    ce = np.asarray(L.cross_entropy(q, jnp.asarray([5, 5]), legal, accept))
    np.testing.assert_allclose(ce, [np.log(np.e ** 1.0 + np.e ** 1.5) - 1.0, 0.0], rtol=1e-6, atol=1e-6)


def test_lane_losses_margin_over_and_its_diagnostic():
    """margin_over='wrong' trains the margin against wrong decisions only; the margin_vs_wrong
    diagnostic is that margin whichever is trained, so under 'all' the gap between the two is the
    part owed to other correct decisions."""
    q, recs = _two_transitions([False, False])  # labels 3 and 4; Q(1) = 1 and Q(2) = 3
    recs = recs.replace(accept=jnp.asarray([mask(3, 1), mask(4, 2)]))  # the high competitors are correct
    values = Config(algo="ahil").values()
    z = jnp.zeros((2, P.N_DECISIONS))
    run = lambda over: np.asarray(LR.lane_losses_for(A.ALGORITHMS["ahil"].terms, margin_over=over)(  # noqa: E731
        q, jnp.zeros(2), z, recs, jnp.zeros(2), values))
    full, wrong = run("all"), run("wrong")
    vs_wrong = len(LR.LOSS_NAMES) + LR.DIAG_NAMES.index("margin_vs_wrong")
    assert full[1] == pytest.approx(((0.8 + 1.0) + (0.8 + 3.0)) / 2, rel=1e-6)
    assert wrong[1] == pytest.approx(0.8, rel=1e-6)  # every wrong competitor has Q 0
    assert full[vs_wrong] == wrong[vs_wrong] == pytest.approx(0.8, rel=1e-6)
    assert Config(algo="ceil").margin_over == Config(algo="ahil").margin_over == "wrong"
    assert Config(algo="hil").margin_over == "all" and Config(algo="ceil", preset="paper").margin_over == "all"


def test_si_weight_scales_self_imitation_in_the_total():
    """One execution record of a successful execution (weight 1): label = its decision 1 (Q 0)
    against competitor 2 (Q 0.5) gives 0.8 + 0.5; si_weight 0.25 puts a quarter of it in the total."""
    recs = RB._zeros(2).replace(kind=jnp.asarray([RB.EXEC, RB.TRANSITION], jnp.uint8),
                                legal=jnp.asarray([mask(1, 2), mask(1, 2)]), decision=jnp.asarray([1, 1]),
                                terminal=jnp.ones(2, bool))
    q = jnp.asarray([q_row({2: 0.5}), q_row({})])
    z, w = jnp.zeros((2, P.N_DECISIONS)), jnp.asarray([1.0, 0.0])
    values = Config(algo="ahil").values(si_weight=1.0)
    f = LR.lane_losses_for(A.ALGORITHMS["ahil"].terms)
    one = np.asarray(f(q, jnp.zeros(2), z, recs, w, values))
    quarter = np.asarray(f(q, jnp.zeros(2), z, recs, w, values.replace(si_weight=jnp.float32(0.25))))
    assert one[2] == quarter[2] == pytest.approx(1.3, rel=1e-6)
    assert quarter[4] == pytest.approx(one[4] - 0.75 * 1.3, rel=1e-6)


def test_success_weight_scales_the_success_term_in_the_total():
    """One outcome record (score 1) at logit 0: BCE log 2; success_weight 0.5 keeps half of it."""
    recs = RB._zeros(1).replace(kind=jnp.asarray([RB.OUTCOME], jnp.uint8), score=jnp.ones(1))
    q, z, w = jnp.zeros((1, P.N_DECISIONS)), jnp.zeros((1, P.N_DECISIONS)), jnp.zeros(1)
    values = Config(algo="ceil").values(td_weight=1.0)
    f = LR.lane_losses_for(A.ALGORITHMS["ceil"].terms)
    one = np.asarray(f(q, jnp.zeros(1), z, recs, w, values))
    half = np.asarray(f(q, jnp.zeros(1), z, recs, w, values.replace(success_weight=jnp.float32(0.5))))
    assert one[3] == half[3] == pytest.approx(np.log(2), rel=1e-6)
    assert one[4] == pytest.approx(np.log(2), rel=1e-6) and half[4] == pytest.approx(0.5 * np.log(2), rel=1e-6)


def test_margin_push_down_holds_the_labels_value_and_moves_only_the_competitor():
    """margin_push='down' (SPEC 7c's known risk): the margin's value is unchanged, its gradient
    reaches the best competitor (+1) and not the label (0), where 'both' (SPEC 6) moves the label
    too (-1).  Q = (1, 0.5, [do] 9), label 0, margin 0.8: loss 0.3 either way; [do] is never a
    competitor."""
    q = jnp.zeros((1, P.N_DECISIONS)).at[0, 0].set(1.0).at[0, 1].set(0.5).at[0, P.DO].set(9.0)
    legal = jnp.zeros((1, P.N_DECISIONS), bool).at[0, [0, 1, P.DO]].set(True)
    for push, label_grad in ((True, -1.0), (False, 0.0)):
        f = lambda q: L.margins(q, jnp.asarray([0]), legal, 0.8, push_label=push).sum()  # noqa: E731
        assert float(f(q)) == pytest.approx(0.3, abs=1e-6)
        g = np.asarray(jax.grad(f)(q))[0]
        assert g[0] == label_grad and g[1] == 1.0 and g[P.DO] == 0.0
    # through the fused loss: self-imitation holds the taken decision's value too
    recs = _records_for_push()
    for mode, label_grad in (("both", -1.0), ("down", 0.0)):
        fn = LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, margin_push=mode)
        total = lambda q: fn(q, jnp.zeros(2), jnp.zeros((2, P.N_DECISIONS)), recs, jnp.ones(2),  # noqa: E731
                             Config(preset="paper").values(td_weight=0.0, si_weight=0.1))[4]
        g = np.asarray(jax.grad(total)(jnp.zeros((2, P.N_DECISIONS)).at[:, 0].set(1.0).at[:, 1].set(0.5)))
        assert g[0, 0] == label_grad and g[0, 1] == 1.0  # the labelled transition
        assert g[1, 0] == label_grad * 0.1 and g[1, 1] == pytest.approx(0.1)  # the execution record (si_weight 0.1)
    with pytest.raises(ValueError, match="margin_push 'down' is only for ceil"):
        Config(algo="ahil", margin_push="down")


def _records_for_push(ret=(jnp.nan, jnp.nan)):
    """A labelled TRANSITION (label 0) and an EXEC record (decision 0), legal {0, 1}; ``ret``:
    their returns as ``replay.sample`` fills them in (NaN: unknown)."""
    n = 2
    legal = jnp.zeros((n, P.N_DECISIONS), bool).at[:, [0, 1]].set(True)
    z = jnp.zeros(n, jnp.int32)
    snap = dict(cells=jnp.zeros((n, 10, 10), jnp.uint8), agent=jnp.zeros((n, 2), jnp.uint8),
                inventory=jnp.zeros((n, 19), jnp.uint8))
    return RB.Records(kind=jnp.asarray([RB.TRANSITION, RB.EXEC], jnp.uint8), **snap, intention=z, legal=legal,
                      decision=z, reward=jnp.zeros(n), label=z, has_label=jnp.asarray([True, False]),
                      next_cells=snap["cells"], next_agent=snap["agent"], next_inventory=snap["inventory"],
                      next_intention=z, next_legal=legal, terminal=jnp.ones(n, bool), corrected=jnp.zeros(n, bool),
                      exec_id=z, score=jnp.zeros(n), accept=jnp.zeros((n, P.N_DECISIONS), bool), episode_id=z,
                      return_before=jnp.zeros(n), discount=jnp.ones(n), ret=jnp.asarray(ret, jnp.float32))


def test_policy_td_bootstraps_on_what_the_learner_would_do_next():
    """jcom='head': Q_com's target is r + gamma * max(Q_com(s', [do]) where legal, Q_com(s', u')
    with u' Q's talking argmax at s') -- not Q_com's own max over the talking decisions."""
    q_com = jnp.zeros((3, P.N_DECISIONS))
    q_next = jnp.zeros((3, P.N_DECISIONS)).at[:, 4].set(1.0)  # Q says decision 4 at s'
    q_com_next = jnp.zeros((3, P.N_DECISIONS)).at[:, 4].set(-0.3).at[:, 5].set(9.0).at[:, P.DO].set(-0.1)
    legal = jnp.zeros((3, P.N_DECISIONS), bool).at[:, [4, 5]].set(True).at[0, P.DO].set(True)
    terminal = jnp.asarray([False, False, True])
    err = np.asarray(L.policy_td_errors(q_com, jnp.zeros(3, jnp.int32), jnp.full(3, -0.01), q_com_next, q_next, legal,
                                        terminal, 0.5))
    # row 0: [do] legal, max(-0.1, -0.3) = -0.1; row 1: -0.3; row 2: terminal
    np.testing.assert_allclose(err, [(-0.01 - 0.05) ** 2, (-0.01 - 0.15) ** 2, 0.01 ** 2], rtol=1e-5)
    # through the fused loss, TD moves Q_com only and the margin Q only
    fn = LR.lane_losses_for(A.ALGORITHMS["ceil"].terms)
    recs = _records_for_push()
    q60 = jnp.zeros((2, 2 * P.N_DECISIONS)).at[:, 1].set(0.5)
    g_td = np.asarray(jax.grad(lambda q: fn(q, jnp.zeros(2), jnp.zeros((2, 2 * P.N_DECISIONS)), recs, jnp.ones(2),
                                            Config(preset="paper").values(td_weight=1.0))[0])(q60.at[0, P.N_DECISIONS].set(1.0)))
    assert np.abs(g_td[:, :P.N_DECISIONS]).sum() == 0 and g_td[0, P.N_DECISIONS] != 0
    g_m = np.asarray(jax.grad(lambda q: fn(q, jnp.zeros(2), jnp.zeros((2, 2 * P.N_DECISIONS)), recs, jnp.ones(2),
                                           Config(preset="paper").values())[1])(q60))
    assert np.abs(g_m[:, P.N_DECISIONS:]).sum() == 0 and g_m[0, 0] != 0
    with pytest.raises(ValueError, match="jcom 'head' is only for ceil with do_rule 'argmax'"):
        Config(algo="ceil", do_rule="gate", jcom="head")


def test_policy_td_bounded_by_zero_caps_a_positive_bootstrap_only():
    """jcom_bound 'zero': V(s') is at most 0 (a cost-only objective has no positive value): a
    bootstrap of +0.4 counts as 0, one of -0.3 is left as it is; the fused loss passes the bound."""
    q_com = jnp.zeros((2, P.N_DECISIONS))
    q_next = jnp.zeros((2, P.N_DECISIONS)).at[:, 4].set(1.0)  # Q says decision 4 at s'
    q_com_next = jnp.zeros((2, P.N_DECISIONS)).at[0, 4].set(0.4).at[1, 4].set(-0.3)
    legal = jnp.zeros((2, P.N_DECISIONS), bool).at[:, 4].set(True)
    args = (q_com, jnp.zeros(2, jnp.int32), jnp.full(2, -0.01), q_com_next, q_next, legal, jnp.zeros(2, bool), 0.5)
    np.testing.assert_allclose(np.asarray(L.policy_td_errors(*args)), [(-0.01 + 0.2) ** 2, (-0.01 - 0.15) ** 2],
                               rtol=1e-5)
    np.testing.assert_allclose(np.asarray(L.policy_td_errors(*args, bound=0.0)), [0.01 ** 2, (-0.01 - 0.15) ** 2],
                               rtol=1e-5)
    recs = _records_for_push()
    recs = recs.replace(terminal=jnp.zeros(2, bool), next_legal=recs.legal.at[:, 1].set(True))
    nxt = jnp.zeros((2, 2 * P.N_DECISIONS)).at[:, P.N_DECISIONS + 1].set(5.0).at[:, 1].set(1.0)
    values = Config(preset="paper").values(td_weight=1.0)
    td = {b: float(LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, jcom_bound=b)(
        jnp.zeros((2, 2 * P.N_DECISIONS)), jnp.zeros(2), nxt, recs, jnp.ones(2), values)[0]) for b in ("none", "zero")}
    assert td["zero"] < td["none"]  # the +5 bootstrap capped at 0


def test_jcom_target_mc_regresses_q_com_on_the_known_return_and_reports_the_gap():
    """jcom_target 'mc': the TD term is the mean of (Q_com(s,u) - ret)^2 over the transitions whose
    return is known, the target network's values unused; its gradient reaches Q_com alone.  The
    'td' target of the same records is the bootstrap's.  ``return_gap`` (the last diagnostic):
    the mean of Q_com(s,u) - ret over them (0.1 - (-0.3) = 0.4 here)."""
    recs = _records_for_push(ret=(-0.3, jnp.nan))  # the TRANSITION's return -0.3; the EXEC record none
    q60 = jnp.zeros((2, 2 * P.N_DECISIONS)).at[0, P.N_DECISIONS].set(0.1)  # Q_com(s, 0) = 0.1
    values = Config(preset="paper").values(td_weight=1.0)
    junk = jnp.full((2, 2 * P.N_DECISIONS), 7.0)  # a target network's values: must not matter
    mc = LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, jcom_target="mc")
    out = np.asarray(mc(q60, jnp.zeros(2), junk, recs, jnp.ones(2), values))
    assert out[0] == pytest.approx(0.4 ** 2, rel=1e-5)
    assert out[-1] == pytest.approx(0.4, rel=1e-5) and LR.DIAG_NAMES[-1] == "return_gap"
    g = np.asarray(jax.grad(lambda q: mc(q, jnp.zeros(2), junk, recs, jnp.ones(2), values)[0])(q60))
    assert np.abs(g[:, :P.N_DECISIONS]).sum() == 0 and g[0, P.N_DECISIONS] == pytest.approx(2 * 0.4, rel=1e-5)
    assert np.abs(g[1]).sum() == 0  # the EXEC record has no target
    td = LR.lane_losses_for(A.ALGORITHMS["ceil"].terms)  # the bootstrap: r + gamma * 7 (terminal: r = 0)
    out_td = np.asarray(td(q60, jnp.zeros(2), junk, recs, jnp.ones(2), values))
    assert out_td[0] == pytest.approx(0.1 ** 2, rel=1e-5)  # terminal=True in these records: target 0
    assert out_td[-1] == pytest.approx(0.4, rel=1e-5)  # the gap is reported whatever the target
    # no known return: no term (0), no gap
    none = LR.lane_losses_for(A.ALGORITHMS["ceil"].terms, jcom_target="mc")(
        q60, jnp.zeros(2), junk, _records_for_push(), jnp.ones(2), values)
    assert float(none[0]) == 0.0 and float(none[-1]) == 0.0
