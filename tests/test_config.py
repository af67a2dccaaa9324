"""Configuration (Config, Values): bad input is refused up front with a ValueError naming what is
allowed, good input is accepted, and random input (property-based) never escapes as another
exception type or yields a Config whose fields the program cannot use."""
import dataclasses
import math

import jax.numpy as jnp
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from ceil_jax import tasks as T
from ceil_jax.config import (ALGOS, EXEC_NOOPS, IMITATION_LOSSES, INTENTION_INPUTS, KERNEL_INITS, LANE_MAPS, MARGIN_OVER, NORMS,
                             PRESETS, TEACHERS, UPDATE_UNITS, Config, Values)
from ceil_jax.config import FIELDS as CONFIG_FIELDS


@pytest.mark.parametrize("kwargs, names", [
    (dict(algo="dqn"), ("dqn",) + ALGOS),
    (dict(teacher="oracle"), ("oracle",) + TEACHERS),
    (dict(beta=1.5), ("beta", "[0, 1]")),
    (dict(beta_end=-0.1), ("beta_end", "[0, 1]")),
    (dict(beta_decay=0.0), ("beta_decay", "(0, 1]")),
    (dict(preset="fast"), ("fast", "default", "paper")),
    (dict(intention_input="middle"), ("middle", "late", "early")),
    (dict(norm="batch"), ("batch", "none", "layer")),
    (dict(imitation_loss="l2"), ("l2", "margin", "ce")),
    (dict(algo="ceil", imitation_loss="ce"), ("'ce'", "hil and fil", "margin")),
    (dict(grad_clip=-1.0), ("grad_clip", ">= 0")),
    (dict(grad_clip=float("nan")), ("grad_clip",)),
    (dict(exec_cap_scale=0.0), ("exec_cap_scale", "None or a finite number > 0")),
    (dict(exec_cap_scale=float("inf")), ("exec_cap_scale", "> 0")),
    (dict(exec_cap_scale="2"), ("exec_cap_scale", "number")),
    (dict(td_corrected="no"), ("td_corrected", "True or False")),
    (dict(margin_over="correct"), ("margin_over", "all", "wrong")),
    (dict(exec_noops="skip"), ("exec_noops", "imitate", "drop")),
    (dict(algo="hil", exec_noops="drop"), ("exec_noops", "ceil and ahil", "hil writes no execution records", "'imitate'")),
    (dict(batch_shares=(0.5, 0.5)), ("batch_shares", "uniform", "three fractions")),
    (dict(batch_shares=(0.5, 0.5, 0.5)), ("batch_shares", "summing to 1")),
    (dict(batch_shares="even"), ("batch_shares", "uniform")),
    (dict(algo="hil", batch_shares=(0.5, 0.25, 0.25)), ("hil", "uniform", "(1, 0, 0)")),
    (dict(replay_split=(1.0, 0.0, 0.0), batch_shares=(0.5, 0.25, 0.25)), ("replay_split", "exec")),
    (dict(task="get_wood"), ("get_wood", "bake_pork", "bake_beef", "smelt_silver")),
    (dict(task="bake_bread"), ("bake_bread", "bake_pork", "get_wood")),
    (dict(layout="eval"), ("eval", "train", "shifted")),
    (dict(n_worlds=0), ("n_worlds", "positive integer")),
    (dict(n_worlds=-3), ("n_worlds", "positive integer")),
    (dict(n_worlds=2.5), ("n_worlds", "positive integer")),
    (dict(n_worlds=True), ("n_worlds", "positive integer")),
    (dict(episode_cap=0), ("episode_cap", "positive integer")),
    (dict(episode_cap=-5), ("episode_cap", "positive integer")),
    (dict(decision_cap=0), ("decision_cap", "positive integer")),
    (dict(exec_cap=-1), ("exec_cap", "positive integer")),
    (dict(bank_size=0), ("bank_size", "positive integer")),
    (dict(known=("get_wood", "chop_tree")), ("chop_tree", "get_wood", "bake_pork")),
    (dict(rho_rate=0.0), ("rho_rate",)),
    (dict(rho_rate=1.5), ("rho_rate",)),
    (dict(rho_rate=float("nan")), ("rho_rate",)),
    (dict(rho_floor=0.0), ("rho_floor",)),
    (dict(rho_floor=float("inf")), ("rho_floor",)),
    (dict(budget=0), ("budget", "positive integer")),
    (dict(budget=-5), ("budget", "positive integer")),
    (dict(budget=2 ** 31), ("budget", "2**31 - 1")),
    (dict(seeds=1025), ("seeds", "at most 1,024")),
    (dict(seeds=4323197031), ("seeds", "at most 1,024")),
    (dict(rho_rule="talking"), ("talking", "executions", "pops")),
    (dict(level_rule="stack"), ("stack", "tree", "depth")),
    (dict(batch_size=512, replay_capacity=256), ("batch_size", "larger than the replay")),
    (dict(lane_map="pmap"), ("pmap",) + LANE_MAPS),
    (dict(replay_ratio=float("nan")), ("replay_ratio",)),
    (dict(kernel_init="orthogonal"), ("orthogonal",) + KERNEL_INITS),
    (dict(frl_eps_start=0.1, frl_eps_end=0.5), ("frl epsilon", "end <= start")),
    (dict(own_episodes=1.5), ("own_episodes", "[0, 1]")),
    (dict(own_episodes=float("nan")), ("own_episodes", "[0, 1]")),
    (dict(own_episodes=True), ("own_episodes", "[0, 1]")),
    (dict(algo="frl", own_episodes=0.2), ("own_episodes", "frl")),
    (dict(own_mode="fly"), ("fly", "talk", "execute")),
    (dict(jcom_bound="one"), ("one", "none", "zero")),
    (dict(algo="ceil", jcom="shared", jcom_bound="zero"), ("jcom_bound 'zero'", "jcom 'head'", "'shared'")),
    (dict(algo="ceil", jcom_bound="zero"), ("jcom_bound 'zero'", "'mc' has none", "jcom_target 'td'")),  # ceil's default head is on mc
    (dict(algo="ceil", jcom="head", do_rule="gate"), ("jcom 'head'", "do_rule 'argmax'", "'gate'", "jcom 'shared'")),
    (dict(algo="ahil", jcom_target="mc"), ("jcom_target 'mc'", "jcom 'head'", "'shared'")),
    (dict(jcom_target="tv"), ("tv", "td", "mc")),
    (dict(algo="ceil", jcom="shared", jcom_target="mc"), ("jcom_target 'mc'", "jcom 'head'", "'shared'")),
    (dict(algo="ceil", jcom="head", jcom_target="mc", jcom_bound="zero"), ("jcom_bound 'zero'", "'mc' has none")),
    (dict(algo="hil", own_episodes=0.1, own_mode="execute"), ("own_mode 'execute'", "ceil, ahil", "'hil'")),
])
def test_bad_config_is_rejected_naming_what_is_allowed(kwargs, names):
    with pytest.raises(ValueError) as err:
        Config(**kwargs)
    msg = str(err.value)
    for name in names:
        assert name in msg, f"{name!r} not named in {msg!r}"


def test_the_api_refuses_more_lanes_than_one_program_holds_before_building_anything():
    import jax

    from ceil_jax import driver as DR
    with pytest.raises(ValueError, match="2 cost settings x 513 seeds is 1,026 lanes; at most 1,024"):
        DR.sweep(Config(), [(0.1, 0.2, 0.3), (0.2, 0.2, 0.3)], seeds=513)
    with pytest.raises(ValueError, match="1,025 lanes asked for; at most 1,024"):
        DR.Run(Config(), jax.random.PRNGKey(0), values=[Config().values()] * 1025)
    with pytest.raises(ValueError, match="1,025 lanes asked for; at most 1,024"):
        DR.Run(Config(), jax.random.PRNGKey(0), lanes=1025)


def test_a_main_task_without_a_tree_is_not_offered_as_allowed():
    with pytest.raises(ValueError) as err:
        Config(task="get_wood")
    allowed = str(err.value).split("allowed:")[1]
    assert "get_wood" not in allowed and "get_stone" not in allowed and "make_stick" in allowed


@pytest.mark.parametrize("kwargs, names", [
    (dict(cost_wrong=float("nan")), ("cost_wrong", "finite")),
    (dict(cost_correct=float("inf")), ("cost_correct", "finite")),
    (dict(cost_evaluate=-0.2), ("cost_evaluate", ">= 0")),
    (dict(cost_worng=0.1), ("cost_worng", "cost_wrong", "cost_correct", "cost_evaluate")),
    (dict(lr=0.0), ("lr", "> 0")),
    (dict(eps_talk=1.5), ("eps_talk", "[0, 1]")),
    (dict(gama=0.9), ("gama", "gamma")),
    (dict(si_weight=-1.0), ("si_weight", ">= 0")),
])
def test_bad_values_are_rejected_naming_what_is_allowed(kwargs, names):
    with pytest.raises(ValueError) as err:
        Config(preset="paper").values(**kwargs)
    msg = str(err.value)
    for name in names:
        assert name in msg, f"{name!r} not named in {msg!r}"


def test_good_config_and_values_are_accepted():
    cfg = Config(algo="hil", teacher="performance", beta=1.0, task="smelt_silver", layout="shifted",
                 n_worlds=3, episode_cap=5, known=["get_wood", "make_stick"])
    assert cfg.known == ("get_wood", "make_stick") and hash(cfg) == hash(cfg.replace())
    v = Config(preset="paper").values(cost_wrong=0.1)
    assert v.cost_wrong.dtype == jnp.float32 and float(v.cost_wrong) == pytest.approx(0.1)
    assert float(v.cost_correct) == pytest.approx(0.01) and float(v.cost_evaluate) == pytest.approx(0.2)


# --- property-based: random input gives a usable Config or a one-line ValueError ---------------

FIELDS = set(CONFIG_FIELDS)
POSITIVE_INTS = ("n_worlds", "budget", "seeds", "batch_size", "replay_capacity", "chunk", "target_every",
                 "eval_every", "eval_layouts", "heldout_states")
OPTIONAL_POSITIVE_INTS = ("episode_cap", "decision_cap", "exec_cap", "bank_size")
CHOICES = {"algo": ALGOS, "teacher": TEACHERS, "preset": PRESETS, "task": ("bake_pork", "bake_beef", "smelt_silver"),
           "layout": ("train", "shifted"), "lane_map": LANE_MAPS, "kernel_init": KERNEL_INITS,
           "intention_input": INTENTION_INPUTS, "norm": NORMS, "imitation_loss": IMITATION_LOSSES,
           "update_unit": UPDATE_UNITS, "margin_over": MARGIN_OVER, "exec_noops": EXEC_NOOPS}
FRACTIONS = ("rho_rate", "beta", "beta_end", "beta_decay", "frl_eps_start", "frl_eps_end", "frl_eps_fraction")

# Values of every type a user (or a JSON file, or a typo) could hand over.
EDGES = st.sampled_from([0, -1, 0.0, -0.0, 1, 1.0, 2, 1e-300, 1e300, float("nan"), float("inf"), -float("inf"), True,
                         False, None, "", "1"])
WILD = st.one_of(
    EDGES, EDGES, st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), st.integers(-3, 3),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
    st.sampled_from(["uniform", "train", "ceil", "get_wood", "bake_pork", "1", "0.5", "nan"]),
    st.lists(st.one_of(st.integers(-1, 2), st.floats(0, 1), st.sampled_from(T.NAMES)), max_size=4),
    st.tuples(st.floats(-1, 2), st.floats(-1, 2), st.floats(-1, 2)), st.just(1 + 2j),
    st.dictionaries(st.sampled_from(T.NAMES), st.integers(0, 2), max_size=2))


def _good(name):
    """Values that pass this field's own check (so that random input also reaches later checks)."""
    if name in CHOICES:
        return st.sampled_from(CHOICES[name])
    if name in POSITIVE_INTS:
        return st.integers(1, 5000)
    if name in OPTIONAL_POSITIVE_INTS:
        return st.one_of(st.none(), st.integers(1, 500))
    if name in FRACTIONS:
        return st.floats(0.01, 1.0)
    if name == "known":
        return st.one_of(st.none(), st.lists(st.sampled_from(T.NAMES), max_size=4))
    if name in ("batch_shares", "replay_split"):
        return st.sampled_from([None, "uniform", (1.0, 0.0, 0.0), (0.5, 0.25, 0.25), (0.6, 0.3, 0.1)])
    if name == "td_corrected":
        return st.sampled_from([None, True, False])
    if name in ("learning_starts", "eval_seed"):
        return st.integers(0, 10 ** 6)
    return st.floats(0.0, 100.0)  # rho_floor, replay_ratio, grad_clip


@st.composite
def config_input(draw):
    """Keyword arguments: a few fields with values that pass their own check, and up to two with
    values of any type (so that one bad value is not always hidden behind another)."""
    names = sorted(FIELDS)
    kw = {n: draw(_good(n)) for n in draw(st.lists(st.sampled_from(names), unique=True, max_size=8))}
    kw.update({n: draw(WILD) for n in draw(st.lists(st.sampled_from(names), unique=True, max_size=2))})
    return kw


def _real(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_usable(cfg: Config):
    """What the compiled program and the driver rely on for every accepted Config."""
    assert hash(cfg) == hash(cfg.replace()) and cfg == cfg.replace()
    assert Config(**cfg.as_dict()) == cfg  # its flat form (a run's config.json) builds it again
    for name in POSITIVE_INTS:
        v = getattr(cfg, name)
        assert isinstance(v, int) and not isinstance(v, bool) and v > 0, (name, v)
    for name in OPTIONAL_POSITIVE_INTS:
        v = getattr(cfg, name)
        assert v is None or (isinstance(v, int) and not isinstance(v, bool) and v > 0), (name, v)
    v = cfg.learning_starts
    assert isinstance(v, int) and not isinstance(v, bool) and v >= 0, v
    v = cfg.eval_seed  # a PRNG seed: a 64-bit integer
    assert isinstance(v, int) and not isinstance(v, bool) and -2 ** 63 <= v < 2 ** 63, v
    for name in CHOICES:
        assert getattr(cfg, name) in CHOICES[name], name
    for name in FRACTIONS + ("rho_floor", "replay_ratio", "grad_clip"):
        assert _real(getattr(cfg, name)), (name, getattr(cfg, name))
    assert 0 < cfg.rho_rate <= 1 and cfg.rho_floor > 0 and cfg.replay_ratio > 0 and cfg.grad_clip >= 0
    assert isinstance(cfg.td_corrected, bool)
    assert all(isinstance(k, str) for k in cfg.known_tasks)
    for k in cfg.known_tasks:
        T.index(k)  # raises for an unknown name
    for shares in (cfg.batch_shares, cfg.replay_split):
        assert shares in ("uniform", None) or (len(shares) == 3 and all(_real(x) and x >= 0 for x in shares)), shares
    assert min(cfg.replay_segments) >= 1
    cfg.values()


def config_or_value_error(kw):
    """``Config(**kw)``: the Config, or None after a one-line ValueError; anything else fails."""
    try:
        cfg = Config(**kw)
    except ValueError as e:
        msg = str(e)
        assert msg and "\n" not in msg, f"not a one-line message: {msg!r}"
        return None
    check_usable(cfg)
    return cfg


# Inputs the fuzz found mishandled before the issue #11 fix (a TypeError from comparing before
# checking the type, or a value accepted that the program cannot use); each must be refused.
KNOWN_BAD_CONFIG = [
    dict(rho_rate="x"), dict(rho_rate=None), dict(rho_floor="0.1"), dict(learning_starts="5"), dict(replay_ratio=[1]),
    dict(frl_eps_start="x"), dict(frl_eps_end=None), dict(frl_eps_fraction=1 + 2j), dict(known=5),  # TypeError
    dict(learning_starts=1.5), dict(learning_starts=float("nan")), dict(learning_starts=True),  # accepted, not an int
    dict(eval_seed="x"), dict(eval_seed=1.0), dict(eval_seed=2 ** 70),  # accepted, not a usable PRNG seed
    dict(rho_rate=True), dict(replay_ratio=True),  # a bool taken as a number
]


@pytest.mark.parametrize("kw", KNOWN_BAD_CONFIG, ids=[repr(k) for k in KNOWN_BAD_CONFIG])
def test_known_bad_config_input(kw):
    assert config_or_value_error(kw) is None


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config_input())
def test_random_config_input_gives_a_usable_config_or_a_one_line_value_error(kw):
    config_or_value_error(kw)


VALUE_NAMES = [f.name for f in dataclasses.fields(Values)]


def _good_value(name):
    if name == "lr":
        return st.floats(1e-7, 1.0)
    if name in ("gamma", "eps_talk", "eps_exec", "eps_do", "tau"):
        return st.floats(0.0, 1.0)
    if name == "margin":
        return st.floats(-2.0, 2.0)
    return st.floats(0.0, 10.0)  # costs and weights: >= 0


@st.composite
def values_input(draw):
    """A few Values fields with values in their ranges, and up to two wild entries (any float,
    integer or text as a value; a misspelt name as a key)."""
    kw = {n: draw(_good_value(n)) for n in draw(st.lists(st.sampled_from(VALUE_NAMES), unique=True, max_size=6))}
    wild_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 3, 10 ** 3),
                           st.sampled_from([0.0, -0.0, -1e-9, -1.0, 1.0, 1.0 + 1e-6, 2.0, float("nan"), float("inf"),
                                            "0.5", "x", ""]))
    for _ in range(draw(st.sampled_from([1, 1, 2, 0]))):
        kw[draw(st.sampled_from(VALUE_NAMES + ["gama", "lr_", "costwrong"]))] = draw(wild_value)
    return kw


@settings(max_examples=400, deadline=None)
@given(values_input())
def test_random_values_input_gives_values_or_a_one_line_value_error(kw):
    try:
        v = Config(preset="paper").values(**kw)
    except ValueError as e:
        assert str(e) and "\n" not in str(e)
        return
    for name in VALUE_NAMES:
        x = getattr(v, name)
        assert x.dtype == jnp.float32 and x.shape == () and math.isfinite(float(x)), (name, x)
    assert float(v.lr) > 0 and 0 <= float(v.gamma) <= 1


# Mishandled before the issue #11 fix: TypeError, OverflowError; checked as a float but stored as
# a float32 (found by the fuzz): finite but inf, or a positive lr that is 0
KNOWN_BAD_VALUES = [dict(lr=None), dict(lr=[1e-3]), dict(gamma=10 ** 400), dict(cost_correct=3.4028235677973366e+38),
                    dict(lr=3.5e-161)]


@pytest.mark.parametrize("kw", KNOWN_BAD_VALUES, ids=[repr(k)[:30] for k in KNOWN_BAD_VALUES])
def test_known_bad_values_input(kw):
    try:
        v = Config(preset="paper").values(**kw)
    except ValueError:
        return
    assert float(v.lr) > 0 and all(math.isfinite(float(getattr(v, n))) for n in VALUE_NAMES)
