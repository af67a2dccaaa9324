"""Config by concern: every field lives in exactly one sub-configuration, flat and composed
construction agree, and the caches of compiled programs, evaluators and held-out sets are keyed
on exactly the concerns that shape them (checked field by field, so a new field cannot be left
out of a key)."""
import dataclasses

import pytest

from ceil_jax import replay as RB

from ceil_jax import heldout as HO
from ceil_jax import training as TR
from ceil_jax.config import (CONCERNS, DEFAULTS, FIELD_CONCERN, FIELDS, ActingConfig, Config, NetworkConfig,
                             ProtocolConfig, ScheduleConfig)

# One valid value other than Config(algo="hil")'s for every field.
BASE = dict(algo="hil")
OTHER = dict(
    preset="paper", algo="fil", teacher="language", task="bake_beef", layout="shifted", episode_cap=50,
    decision_cap=70, exec_cap=20, exec_cap_scale=2.0, known=("get_wood",), rho_rate=0.02, rho_floor=0.02,
    rho_rule="pops", level_rule="depth",
    n_worlds=8, bank_size=16, chunk=16,
    intention_input="late", norm="none", activation="leaky_relu", success_head="detached", kernel_init="he_normal", kernels="flax",
    imitation_loss="ce", td_corrected=True, margin_over="wrong", grad_clip=5.0, exec_noops="drop",
    replay_capacity=5000, replay_split=(0.6, 0.3, 0.1), batch_size=64, batch_shares=(1.0, 0.0, 0.0),
    budget=1000, seeds=2, replay_ratio=4.0, update_unit="micro_step", learning_starts=10, target_every=10,
    eval_every=100, beta=0.5, beta_end=0.5, beta_decay=0.5, frl_eps_start=0.9, frl_eps_end=0.1,
    frl_eps_fraction=0.2, redo_every=500, redo_threshold=0.05,
    eval_layouts=10, eval_seed=3, heldout_states=64,
    lane_map="vmap", devices=1, do_rule="gate", do_explore="open", encoder=(16, 32, 64, 64),
    success_labels="outcomes", margin_push="down", hindsight_judge="shortest", jcom="head", jcom_bound="zero", jcom_target="mc",
    own_episodes=0.25,
    own_mode="execute")


def test_every_field_lives_in_exactly_one_concern():
    per_concern = [f.name for cls in CONCERNS.values() for f in dataclasses.fields(cls)]
    assert len(per_concern) == len(set(per_concern)) == len(FIELDS) - 1
    assert set(FIELDS) == set(per_concern) | {"preset"} == set(DEFAULTS) == set(OTHER)
    assert all(FIELD_CONCERN[f] in CONCERNS for f in per_concern)


def test_flat_and_composed_construction_agree():
    flat = Config(algo="ahil", teacher="performance", n_worlds=8, norm="none", budget=500, eval_layouts=7)
    composed = Config(protocol=ProtocolConfig(algo="ahil", teacher="performance"), acting=ActingConfig(n_worlds=8),
                      network=NetworkConfig(norm="none"), schedule=ScheduleConfig(budget=500), eval_layouts=7)
    assert flat == composed and hash(flat) == hash(composed)
    assert flat.acting.n_worlds == flat.n_worlds == 8 and flat.protocol.teacher == "performance"
    # flat fields apply on top of a given sub-configuration; preset-resolved fields are filled in
    over = Config(acting=ActingConfig(n_worlds=8, chunk=4), n_worlds=2)
    assert (over.n_worlds, over.chunk) == (2, 4) and over.batch_size == 192 and over.network.norm == "layer"
    assert Config(**flat.as_dict()) == flat and list(flat.as_dict()) == list(FIELDS)
    assert flat.replace(acting=ActingConfig(n_worlds=3)).n_worlds == 3


def test_bad_construction_is_refused_naming_what_is_allowed():
    with pytest.raises(TypeError, match="n_wrolds.*allowed: preset, algo"):
        Config(n_wrolds=8)
    with pytest.raises(ValueError, match="acting must be a ActingConfig, got dict"):
        Config(acting={"n_worlds": 8})
    with pytest.raises(ValueError, match="n_worlds must be a positive integer"):
        Config(acting=ActingConfig(n_worlds=0))
    with pytest.raises(AttributeError):
        Config().n_wrolds  # noqa: B018


# Fields whose other value the base algorithm refuses: compared on ceil instead.
BASE_OF = {"exec_noops": dict(algo="ceil"), "do_rule": dict(algo="ceil"), "margin_push": dict(algo="ceil"), "jcom": dict(algo="ceil"),
           "own_mode": dict(algo="ceil", own_episodes=0.1), "jcom_bound": dict(algo="ceil", jcom="head"),
           "jcom_target": dict(algo="ceil", jcom="head")}


def _changed(field):
    base = Config(**BASE_OF.get(field, BASE))
    other = base.replace(**{field: OTHER[field]})
    assert getattr(other, field) != getattr(base, field), field  # OTHER differs from the base
    return base, other


@pytest.mark.parametrize("field", FIELDS)
def test_the_compiled_program_is_keyed_on_every_concern_but_the_schedule(field):
    base, other = _changed(field)
    shared = TR.program_config(other) == TR.program_config(base)
    assert shared == (FIELD_CONCERN.get(field) == "schedule"), field


@pytest.mark.parametrize("field", FIELDS)
def test_the_evaluator_is_keyed_on_the_protocol_network_and_evaluation(field):
    base, other = _changed(field)
    shared = TR.evaluation_config(other) == TR.evaluation_config(base)
    assert shared == (FIELD_CONCERN.get(field) not in ("protocol", "network", "evaluation")), field


@pytest.mark.parametrize("field", FIELDS)
def test_the_held_out_set_is_keyed_on_the_protocol(field):
    base, other = _changed(field)
    shared = HO.collection_config(other) == HO.collection_config(base)
    assert shared == (FIELD_CONCERN.get(field) != "protocol"), field


def test_presets_resolve_the_spec_6b_fields():
    paper = Config(preset="paper")
    assert (paper.intention_input, paper.norm, paper.beta, paper.grad_clip, paper.batch_shares) == \
        ("late", "none", 0.0, 0.0, "uniform")
    assert float(paper.values().lr) == pytest.approx(5e-5) and float(Config(algo="hil", preset="paper").values().lr) \
        == pytest.approx(1e-4)
    d = Config()
    assert (d.intention_input, d.norm, d.beta, d.batch_size, d.replay_ratio) == ("early", "layer", 1.0, 192, 12.0)
    assert RB.share_counts(d.batch_size, d.batch_shares) == (128, 32, 32)
    assert Config(algo="hil").batch_shares == "uniform"  # hil writes transitions only
    # an explicit field wins over the preset
    assert Config(preset="paper", norm="layer").norm == "layer"
    # preset values: ceil's TD weight (README Results), 1 under the paper preset and for the others
    assert float(d.values().td_weight) == pytest.approx(0.03) and float(paper.values().td_weight) == 1.0
    # the gate of ceil and ahil (README Results); the SPEC's under the paper preset and for the others
    for algo in ("ceil", "ahil"):
        v = Config(algo=algo).values()
        assert (float(v.eps_do), float(v.tau)) == (pytest.approx(0.003), pytest.approx(0.9)), algo
    for c in (paper, Config(algo="ahil", preset="paper"), Config(algo="hil")):
        assert (float(c.values().eps_do), float(c.values().tau)) == (pytest.approx(0.03), 0.5)
    assert float(Config(algo="ahil").values().td_weight) == 1.0
    assert float(d.values().si_weight) == pytest.approx(0.1) and float(paper.values().si_weight) == 1.0
    assert (d.success_head, paper.success_head, Config(algo="hil").success_head) == ("detached", "shared", "shared")
    assert float(d.values(td_weight=0.5).td_weight) == 0.5  # an explicit value wins
