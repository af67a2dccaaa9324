"""The learner's decision rule (``training.choose``, SPEC 6): the [do] gate, epsilon-greedy
exploration over the legal decisions, greedy evaluation."""

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import Values
from ceil_jax import protocol as P
from ceil_jax import learner as LR


def _choose(q, logit, legal, eps=0.0, gated=True, greedy=False, **values):
    b = q.shape[0]
    return LR.choose(jnp.asarray(q, jnp.float32), jnp.asarray(logit, jnp.float32), jnp.asarray(legal),
                     Values.make(**values), jnp.full(b, eps, jnp.float32), jax.random.PRNGKey(7), gated=gated,
                     greedy=greedy)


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
    u, gate = _choose(q, np.full(b, 9.0), legal, gated=False)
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


