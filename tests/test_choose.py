"""The learner's decision rule (``learner.choose``): SPEC 7c's argmax under the classifier's mask
(ceil), SPEC 6's gate (ahil, and ceil with do_rule='gate'), epsilon-greedy exploration over the
legal decisions, greedy evaluation; each 7c case beside the old rule's answer."""

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import Config
from ceil_jax import protocol as P
from ceil_jax import learner as LR


def _choose(q, logit, legal, eps=0.0, rule="gate", greedy=False, do_explore="take", key=7, **values):
    b = q.shape[0]
    ch = LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                   Config(preset="paper").values(**({"tau": 0.5} | values)), jnp.full(b, eps, jnp.float32), jax.random.PRNGKey(key),
                   rule=rule, greedy=greedy, do_explore=do_explore)
    return ch.u, ch.gate


def test_the_gate_takes_do_and_otherwise_excludes_it():
    """SPEC 6: [do] is taken where it is legal and sigmoid(logit) >= tau (or with probability
    eps_do); otherwise the choice excludes [do] even where Q([do]) is the largest."""
    b = 4
    q = np.zeros((b, P.N_DECISIONS))
    q[:, P.DO] = 5.0  # [do] has the highest value everywhere
    q[:, P.PRIM0 + 2] = 1.0  # the best other decision
    legal = np.ones((b, P.N_DECISIONS), bool)
    legal[3, P.DO] = False  # inside an execution [do] is not legal
    logit = np.array([3.0, -3.0, 0.0, 3.0])  # sigmoid: 0.95, 0.05, 0.5 (= tau: opens), 0.95
    for greedy in (True, False):
        u, gate = _choose(q, logit, legal, eps_do=0.0, greedy=greedy)
        assert np.asarray(gate).tolist() == [True, False, True, True]
        assert np.asarray(u).tolist() == [P.DO, P.PRIM0 + 2, P.DO, P.PRIM0 + 2]
    # eps_do = 1 opens every gate while exploring, never in greedy evaluation
    u, gate = _choose(q, np.full(b, -9.0), legal, eps_do=1.0)
    assert np.asarray(u).tolist() == [P.DO] * 3 + [P.PRIM0 + 2]
    u, gate = _choose(q, np.full(b, -9.0), legal, eps_do=1.0, greedy=True)
    assert not np.asarray(gate).any() and (np.asarray(u) == P.PRIM0 + 2).all()
    # algorithms without a gate never take [do]
    u, gate = _choose(q, np.full(b, 9.0), legal, rule="none")
    assert not np.asarray(gate).any() and (np.asarray(u) == P.PRIM0 + 2).all()


def test_choose_explores_with_epsilon_over_the_legal_decisions_without_do():
    n = 4000
    q = np.zeros((n, P.N_DECISIONS))
    q[:, 3] = 1.0
    legal = np.zeros((n, P.N_DECISIONS), bool)
    legal[:, [3, 7, P.PRIM0, P.DONE, P.DO]] = True
    u, _ = _choose(q, np.full(n, -9.0), legal, eps=0.2, eps_do=0.0)
    counts = {d: int((np.asarray(u) == d).sum()) for d in (3, 7, P.PRIM0, P.DONE, P.DO)}
    assert counts[P.DO] == 0
    # greedy 80%, plus a quarter of the 20% random draws over the 4 legal non-[do] decisions
    assert abs(counts[3] / n - 0.85) < 0.03
    for d in (7, P.PRIM0, P.DONE):
        assert abs(counts[d] / n - 0.05) < 0.015
    assert sum(counts.values()) == n




def _q_cases():
    """Four states where [do] is legal in the first three: Q([do]) the largest (rows 0, 1), below
    the best talking decision (row 2); row 3 is inside an execution ([do] not legal)."""
    q = np.zeros((4, P.N_DECISIONS))
    q[:, P.PRIM0 + 2] = 1.0  # the best talking decision
    q[[0, 1, 3], P.DO] = 5.0
    q[2, P.DO] = 0.5
    legal = np.ones((4, P.N_DECISIONS), bool)
    legal[3, P.DO] = False
    return q, legal


def test_argmax_takes_do_exactly_where_legal_mask_open_and_q_largest():
    """SPEC 7c: [do] is taken where it is legal, the mask is open (sigmoid >= tau) and Q([do]) is
    the argmax; the old rule (gate) takes it wherever the mask opens, whatever Q says."""
    q, legal = _q_cases()
    logit = np.array([3.0, -3.0, 3.0, 3.0])  # mask open, shut, open, open (not legal)
    for greedy in (True, False):
        u, gate = _choose(q, logit, legal, rule="argmax", eps_do=0.0, greedy=greedy)
        assert np.asarray(u).tolist() == [P.DO, P.PRIM0 + 2, P.PRIM0 + 2, P.PRIM0 + 2]
        assert np.asarray(gate).tolist() == [True, False, True, True]
        u_old, _ = _choose(q, logit, legal, rule="gate", eps_do=0.0, greedy=greedy)
        assert np.asarray(u_old).tolist() == [P.DO, P.PRIM0 + 2, P.DO, P.PRIM0 + 2]  # row 2: gate overrides Q


def test_argmax_greedy_decision_is_returned_beside_the_explored_one():
    q, legal = _q_cases()
    logit = np.array([3.0, -3.0, 3.0, 3.0])
    ch = LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                   Config(preset="paper").values(tau=0.5, eps_do=0.0), jnp.ones(4, jnp.float32), jax.random.PRNGKey(0), rule="argmax")
    # eps 1: every decision is a random draw, the greedy one is still the argmax under the mask
    assert np.asarray(ch.greedy).tolist() == [P.DO, P.PRIM0 + 2, P.PRIM0 + 2, P.PRIM0 + 2]
    old = LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                    Config(preset="paper").values(tau=0.5, eps_do=0.0), jnp.ones(4, jnp.float32), jax.random.PRNGKey(0), rule="gate")
    assert np.asarray(old.greedy).tolist() == [P.DO, P.PRIM0 + 2, P.DO, P.PRIM0 + 2]
    none = LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                     Config(preset="paper").values(tau=0.5), jnp.ones(4, jnp.float32), jax.random.PRNGKey(0), rule="none")
    assert (np.asarray(none.greedy) == P.PRIM0 + 2).all() and (np.asarray(none.u) != P.DO).all()


def test_argmax_with_the_mask_shut_never_takes_do_without_exploration():
    """Mask shut everywhere, Q([do]) the largest: no [do] at eps_do 0 even with eps-greedy draws
    (they range over the talking decisions); eps_do 1 takes [do] wherever legal ('take') or only
    lets it into the argmax ('open')."""
    n = 2000
    q = np.zeros((n, P.N_DECISIONS))
    q[:, P.DO] = 5.0
    q[:, 3] = 1.0
    legal = np.zeros((n, P.N_DECISIONS), bool)
    legal[:, [3, 7, P.PRIM0, P.DONE, P.DO]] = True
    shut = np.full(n, -9.0)
    u, gate = _choose(q, shut, legal, eps=0.5, rule="argmax", eps_do=0.0)
    assert not (np.asarray(u) == P.DO).any() and not np.asarray(gate).any()
    u, gate = _choose(q, shut, legal, eps=0.0, rule="argmax", eps_do=1.0)
    assert (np.asarray(u) == P.DO).all() and np.asarray(gate).all()
    u, gate = _choose(q, shut, legal, eps=0.0, rule="argmax", eps_do=1.0, do_explore="open")
    assert (np.asarray(u) == P.DO).all()  # opened, and Q([do]) is the argmax
    q_low = q.copy()
    q_low[:, P.DO] = -5.0
    u, _ = _choose(q_low, shut, legal, eps=0.0, rule="argmax", eps_do=1.0, do_explore="open")
    assert not (np.asarray(u) == P.DO).any()  # opened, but Q says talk
    u, _ = _choose(q_low, shut, legal, eps=0.0, rule="argmax", eps_do=1.0, do_explore="take")
    assert (np.asarray(u) == P.DO).all()  # the exploratory draw executes
    # the rate of exploratory [do]s is eps_do; greedy evaluation never explores
    u, _ = _choose(q, shut, legal, rule="argmax", eps_do=0.1)
    assert abs(float((np.asarray(u) == P.DO).mean()) - 0.1) < 0.025
    u, gate = _choose(q, shut, legal, rule="argmax", eps_do=1.0, greedy=True)
    assert not (np.asarray(u) == P.DO).any() and not np.asarray(gate).any()
    # the old rule: the same (no [do] with the gate shut and eps_do 0)
    u, _ = _choose(q, shut, legal, eps=0.5, rule="gate", eps_do=0.0)
    assert not (np.asarray(u) == P.DO).any()


def test_argmax_epsilon_draws_include_do_where_the_mask_is_open():
    n = 5000
    q = np.zeros((n, P.N_DECISIONS))
    q[:, 3] = 1.0
    legal = np.zeros((n, P.N_DECISIONS), bool)
    legal[:, [3, 7, P.DO]] = True
    u, _ = _choose(q, np.full(n, 9.0), legal, eps=0.3, rule="argmax", eps_do=0.0)
    share = {d: float((np.asarray(u) == d).mean()) for d in (3, 7, P.DO)}
    # greedy 0.7 on decision 3, plus a third of the 0.3 random draws on each of the 3 candidates
    assert abs(share[3] - 0.8) < 0.03 and abs(share[7] - 0.1) < 0.02 and abs(share[P.DO] - 0.1) < 0.02


def test_ahil_keeps_the_gate_and_ceil_takes_the_argmax_by_default():
    from ceil_jax import Config
    import pytest
    assert Config(algo="ceil").do_rule == "argmax" and Config(algo="ahil").do_rule == "gate"
    assert Config(algo="hil").do_rule == "none" and Config(algo="ceil", do_rule="gate").do_rule == "gate"
    for algo, rule in (("ahil", "argmax"), ("hil", "gate"), ("fil", "argmax")):
        with pytest.raises(ValueError, match="do_rule"):
            Config(algo=algo, do_rule=rule)
    with pytest.raises(ValueError, match="allowed: take, open"):
        Config(do_explore="sometimes")
    with pytest.raises(ValueError, match="allowed: hindsight, outcomes"):
        Config(success_labels="mine")


def test_a_separate_jcom_head_decides_do_against_the_decision_q_picks():
    """jcom='head': Q picks the talking decision (argmax over the talking candidates); where the
    mask lets [do] in, Q_com([do]) against Q_com of that decision decides.  Row 0: Q_com prefers
    [do]; row 1: Q_com prefers the talk; row 2: the mask is shut; Q([do]) is never read."""
    q = np.zeros((3, P.N_DECISIONS))
    q[:, 3] = 1.0  # Q picks decision 3
    q[:, P.DO] = -9.0
    q_com = np.zeros((3, P.N_DECISIONS))
    q_com[:, 3] = -0.5
    q_com[:, 7] = 5.0  # Q_com's largest talking value is not what Q says: it does not count
    q_com[[0, 2], P.DO] = -0.2
    q_com[1, P.DO] = -0.9
    legal = np.zeros((3, P.N_DECISIONS), bool)
    legal[:, [3, 7, P.DO]] = True
    logit = np.array([3.0, 3.0, -3.0])
    ch = LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                   Config(preset="paper").values(tau=0.5, eps_do=0.0), jnp.zeros(3), jax.random.PRNGKey(0), rule="argmax",
                   q_com=jnp.asarray(q_com, jnp.float32))
    assert np.asarray(ch.u).tolist() == [P.DO, 3, 3] and np.asarray(ch.greedy).tolist() == [P.DO, 3, 3]
    # without the head, Q's own [do] value (-9) decides: never
    ch = LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                   Config(preset="paper").values(tau=0.5, eps_do=0.0), jnp.zeros(3), jax.random.PRNGKey(0), rule="argmax")
    assert np.asarray(ch.u).tolist() == [3, 3, 3]
