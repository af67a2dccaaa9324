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
    intention_input="late", norm="none", activation="relu", success_head="detached", kernel_init="he_normal", kernels="flax",
    imitation_loss="ce", td_corrected=True, margin_over="wrong", grad_clip=5.0, exec_noops="drop",
    replay_capacity=5000, replay_split=(0.6, 0.3, 0.1), batch_size=64, batch_shares=(1.0, 0.0, 0.0),
    budget=1000, seeds=2, replay_ratio=4.0, update_unit="micro_step", learning_starts=10, target_every=10,
    eval_every=100, beta=0.5, beta_end=0.5, beta_decay=0.5, frl_eps_start=0.9, frl_eps_end=0.1,
    frl_eps_fraction=0.2, redo_every=500, redo_threshold=0.05,
    eval_layouts=10, eval_seed=3, heldout_states=64,
    lane_map="vmap", devices=1, do_rule="gate", do_explore="open", encoder=(16, 32, 64, 96, 64),
    success_labels="outcomes", margin_push="down", hindsight_judge="shortest", jcom="head", jcom_bound="zero", jcom_target="mc",
    own_episodes=0.25,
    own_mode="execute", idle_lanes="compute")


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
BASE_OF = {"exec_noops": dict(algo="ceil"), "do_rule": dict(algo="ceil", jcom="shared"), "margin_push": dict(algo="ceil"),
           "jcom": dict(algo="ceil", jcom="shared", jcom_target="td"), "own_mode": dict(algo="ceil", own_mode="talk"),
           "jcom_bound": dict(algo="ceil", jcom_target="td"), "jcom_target": dict(algo="ceil", jcom_target="td")}


def _changed(field):
    """The base Config and one that differs from it in ``field`` alone (every other field as the
    base resolved it, so the preset and the rule resolve nothing afresh)."""
    base = Config(**BASE_OF.get(field, BASE))
    other = Config(**(base.as_dict() | {field: OTHER[field]}))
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
    # the mask (ceil) and the gate (ahil) at one tau (docs/presets.md); the SPEC's under the paper preset and for
    # the others
    for algo in ("ceil", "ahil"):
        v = Config(algo=algo).values()
        assert (float(v.eps_do), float(v.tau)) == (pytest.approx(0.003), pytest.approx(0.3)), algo
    for c in (paper, Config(algo="ahil", preset="paper"), Config(algo="hil")):
        assert (float(c.values().eps_do), float(c.values().tau)) == (pytest.approx(0.03), 0.5)
    assert float(Config(algo="ahil").values().td_weight) == 1.0
    assert float(d.values().si_weight) == pytest.approx(0.1) and float(paper.values().si_weight) == 1.0
    assert (d.success_head, paper.success_head, Config(algo="hil").success_head) == ("detached", "shared", "shared")
    assert float(d.values(td_weight=0.5).td_weight) == 0.5  # an explicit value wins


def test_spec_7c_fields_resolve_per_algorithm_and_per_do_rule():
    """ceil's and ahil's classifier recipe is the default preset's per-algorithm fields, J_com's own
    head its (ceil, argmax) fields: ceil with section 6's gate takes a shared Q, hil none of them, the
    paper preset SPEC 7c as written; a field given wins, and replace resolves the rest afresh."""
    hindsight = ("outcome", 0.1, "execute", (0.5, 0.498, 0.002))
    as_written = ("teacher", 0.0, "talk", None)

    def labels(c):
        return (c.hindsight_judge, c.own_episodes, c.own_mode, c.replay_split)

    ceil, gate, ahil, hil = Config(), Config(do_rule="gate"), Config(algo="ahil"), Config(algo="hil")
    assert (ceil.do_rule, ceil.jcom, ceil.jcom_target) == ("argmax", "head", "mc")
    assert (gate.jcom, gate.jcom_target, ahil.jcom, ahil.jcom_target) == ("shared", "td", "shared", "td")
    assert labels(ceil) == labels(gate) == labels(ahil) == hindsight and labels(hil) == as_written
    paper = Config(preset="paper")
    assert (paper.do_rule, paper.jcom, paper.jcom_target) == ("argmax", "shared", "td") and labels(paper) == as_written
    assert ceil.replay_segments == (500_000, 498_000, 2_000) and hil.replay_segments == (999_998, 1, 1)
    # given fields win; a shared Q's J_com is its TD without naming it
    assert Config(jcom="shared").jcom_target == "td" and Config(own_episodes=0.0).own_mode == "execute"
    assert Config(hindsight_judge="shortest", own_episodes=0.25).own_episodes == 0.25
    # replace starts again from what was given: the rule's fields follow the rule, the algorithm's the algorithm
    assert ceil.replace(do_rule="gate") == gate and gate.replace(do_rule="argmax") == ceil
    assert Config(n_worlds=8).replace(algo="hil") == Config(algo="hil", n_worlds=8)
    assert ceil.replace(jcom_target="td").replace(do_rule="gate").jcom_target == "td"
