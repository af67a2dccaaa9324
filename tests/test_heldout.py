"""The fixed held-out set of expert-labelled states behind the live accuracy columns."""
import jax
import numpy as np
import pytest

from ceil_jax import Config
from ceil_jax import heldout as HO
from ceil_jax import oracle as O
from ceil_jax import protocol as P
from ceil_jax import tasks as T


@pytest.mark.parametrize("algo", ["hil", "fil"])
def test_expert_states_carry_what_the_teacher_accepts(algo):
    proto = P.make(Config(algo=algo, task="make_stick", n_worlds=4))
    cells, agent, inv, intent, legal, correct, nav = (np.asarray(x) for x in HO.expert_states(proto, 300))
    assert cells.shape == (300, 10, 10) and legal.shape == correct.shape == (300, P.N_DECISIONS)
    assert not legal[:, P.DO].any()
    assert (correct <= legal).all() and correct.any(1).all()
    tasks_ok = algo == "hil"
    assert correct[:, :T.N_TASKS].any() == tasks_ok  # fil's teacher answers with primitives only
    assert 0 < nav.sum() < 300
    # a navigation state accepts exactly one decision: the expert's move for that intention
    for i in np.flatnonzero(nav)[:40]:
        a = int(O.expert_primitive(cells[i], agent[i], int(intent[i]))) if tasks_ok else None
        assert correct[i].sum() == 1 and P.PRIM0 <= np.argmax(correct[i]) < P.PRIM0 + 4
        if a is not None:
            assert np.argmax(correct[i]) == P.PRIM0 + a
    # the set is fixed: the same seed gives the same states, another seed others
    again = HO.expert_states(proto, 300)
    np.testing.assert_array_equal(np.asarray(again[0]), cells)
    assert not np.array_equal(np.asarray(HO.expert_states(proto, 300, seed=1)[0]), cells)


def test_too_many_states_asked_is_refused():
    proto = P.make(Config(algo="hil", task="make_stick", n_worlds=4))
    with pytest.raises(ValueError, match="fewer than"):
        HO.expert_states(proto, 10**7)
