"""The fixed held-out set of expert-labelled states behind the live accuracy columns."""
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
    # the set is fixed: computed afresh, the same seed gives the same states (once, for hil);
    # another seed gives others
    if algo == "hil":
        for a, b in zip(HO._collect(proto, 300, 0), (cells, agent, inv, intent, legal, correct, nav)):
            np.testing.assert_array_equal(np.asarray(a), b)
    assert not np.array_equal(np.asarray(HO.expert_states(proto, 300, seed=1)[0]), cells)


def test_the_set_is_shared_by_configurations_with_the_same_protocol_only():
    base = Config(algo="hil", task="make_stick", n_worlds=4)
    first = HO.expert_states(P.make(base), 300)
    # learner and driver fields do not change the protocol: the one set computed is reused
    same = base.replace(n_worlds=8, batch_size=32, budget=500, replay_ratio=3.0, norm="none", eval_layouts=7)
    assert HO.expert_states(P.make(same), 300) is first
    # a protocol field does: another set, with other states
    other = HO.expert_states(P.make(base.replace(algo="fil")), 300)
    assert other is not first
    assert not np.array_equal(np.asarray(other[5]), np.asarray(first[5]))


def test_every_config_field_the_protocol_reads_keys_the_held_out_sets():
    """A source scan: the held-out sets are keyed on ``Config.protocol``, so every Config field
    read by the protocol's modules must live in ProtocolConfig, or be one that the collection
    configuration sets itself (the acting fields, and beta); otherwise two different protocols
    would share one held-out set."""
    import dataclasses
    import pathlib
    import re

    import ceil_jax
    from ceil_jax.config import FIELDS, ActingConfig, ProtocolConfig
    protocol = {f.name for f in dataclasses.fields(ProtocolConfig)}
    derived = {"task_id": "task", "layout_params": "layout", "known_tasks": "known"}
    collection = HO.collection_config(Config(algo="fil", beta=0.0, n_worlds=3))
    fixed = {f.name for f in dataclasses.fields(ActingConfig)} | {"beta"}
    # (do_rule's default is the algorithm's own)
    assert all(getattr(collection, f) == getattr(Config(algo="fil"), f) for f in fixed - {"n_worlds", "bank_size"})
    root = pathlib.Path(ceil_jax.__file__).parent
    read = set()
    for name in ("protocol.py", "conversation.py", "teachers.py", "records.py", "decisions.py", "algorithms.py",
                 "evaluation.py", "oracle.py", "scripted.py", "heldout.py", "world.py", "tasks.py", "rules.py"):
        read |= set(re.findall(r"\b(?:config|cfg)\.([a-z_]+)", (root / name).read_text()))
    read = {derived.get(r, r) for r in read} & set(FIELDS)
    assert "episode_cap" in read and "algo" in read and "beta" in read  # the scan finds the reads
    assert read - fixed <= protocol, read - fixed - protocol
    assert collection.protocol == Config(algo="fil").protocol  # the protocol is kept


def test_too_many_states_asked_is_refused():
    proto = P.make(Config(algo="hil", task="make_stick", n_worlds=4))
    with pytest.raises(ValueError, match="fewer than"):
        HO.expert_states(proto, 10**7)
