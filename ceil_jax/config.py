"""Configuration: ``Config`` (static, hashable) and ``Values`` (a pytree of sweepable numbers).

``Config`` composes one frozen sub-configuration per concern (``CONCERNS``, in ``concerns.py``
with every field's meaning): protocol, acting, network, loss, replay, schedule, evaluation,
placement; its defaults are the preset table's (``presets.py``).  It is built from flat field names
(``Config(algo="hil", n_worlds=8)``, as the CLI, ``--set`` and a run's config.json spell them) or
from sub-configurations, and reads flat (``config.n_worlds`` is ``config.acting.n_worlds``).  The
caches of compiled programs, evaluators and held-out sets are keyed on the sub-configurations that
shape them (``training.program_key``, ``training.evaluation_config``, ``heldout.expert_states``),
so a field added to a concern keys every cache that concern keys.  Everything is validated at
construction time, before any jit.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import jax.numpy as jnp
import numpy as np
from flax import struct

from . import tasks as T
from . import world as W
from .presets import ALGOS, PAPER_LR, PRESET_TABLE, PRESETS, SPEC_VALUES, preset_fields, preset_values  # noqa: F401
from .concerns import (ALGO_DO_RULE, CONCERNS, DEFAULT_KNOWN, DEFAULTS, DO_EXPLORES, DO_RULES, EXEC_NOOPS,  # noqa: F401
                       FIELD_CONCERN, FIELDS, HAS_EXECUTIONS, HINDSIGHT_JUDGES, OWN_MODES, JCOM_BOUNDS, JCOM_TARGETS, IMITATION_LOSSES, INTENTION_INPUTS,
                       IDLE_LANES, JCOMS, KERNEL_INITS, KERNELS, LANE_MAPS, LEVEL_RULES, MARGIN_OVER, MARGIN_PUSHES, MAX_CHANNELS,
                       MAX_LANES, NORMS, ACTIVATIONS, RHO_RULES, SETTING_DEFAULTS, SETTINGS, SUCCESS_HEADS, SUCCESS_LABELS, TEACHERS,
                       UPDATE_UNITS, ActingConfig, EvaluationConfig, LossConfig, NetworkConfig, PlacementConfig,
                       ProtocolConfig, ReplayConfig, ScheduleConfig, _choice, _encoder, _fractions, _number,
                       _positive_int)


@dataclasses.dataclass(frozen=True, init=False)
class Config:
    """Static configuration of a learner-teacher system (hashable; changes recompile): a preset
    and one sub-configuration per concern (``CONCERNS``; their docstrings describe every field).

    ``Config(**flat_fields)`` or ``Config(protocol=ProtocolConfig(...), ..., **flat_fields)`` (flat
    fields apply on top of the given sub-configurations); ``config.n_worlds`` reads a field from
    its concern.  Fields left None take the preset's value (``preset_fields``: intention_input,
    norm, imitation_loss, beta, beta_end, beta_decay, td_corrected, grad_clip, batch_shares,
    replay_ratio, update_unit, margin_over, batch_size, success_head, encoder, activation, jcom,
    jcom_target, hindsight_judge, own_episodes, own_mode, replay_split; some per algorithm, J_com's
    per do_rule), and ``values()`` gives the preset's learning rate and other Values
    (``preset_values``)."""

    preset: str
    protocol: ProtocolConfig
    acting: ActingConfig
    network: NetworkConfig
    loss: LossConfig
    replay: ReplayConfig
    schedule: ScheduleConfig
    evaluation: EvaluationConfig
    placement: PlacementConfig

    def __init__(self, preset: str = "default", **kw):
        parts = {}
        given_parts = {}
        for concern, cls in CONCERNS.items():
            part = given_parts[concern] = kw.pop(concern, None)
            if part is None:
                part = cls()
            elif not isinstance(part, cls):
                raise ValueError(f"{concern} must be a {cls.__name__}, got {type(part).__name__}")
            parts[concern] = part
        unknown = sorted(set(kw) - set(FIELD_CONCERN))
        if unknown:
            raise TypeError(f"Config got unknown field(s) {', '.join(unknown)}; allowed: {', '.join(FIELDS)}")
        given = {f.name: getattr(part, f.name) for part in given_parts.values() if part is not None
                 for f in dataclasses.fields(part) if getattr(part, f.name) is not None}
        for concern in parts:
            own = {k: v for k, v in kw.items() if FIELD_CONCERN[k] == concern}
            if own:
                parts[concern] = dataclasses.replace(parts[concern], **own)
        given = {k: v for k, v in (given | kw).items() if v is not None}
        object.__setattr__(self, "_given", given)  # what was given, not resolved: ``replace`` starts from it
        object.__setattr__(self, "preset", preset)
        for concern, part in parts.items():
            object.__setattr__(self, concern, part)
        self._validate()

    def __getattr__(self, name):
        """A flat field, read from its concern (only called when ordinary lookup fails)."""
        concern = FIELD_CONCERN.get(name)
        if concern is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return getattr(object.__getattribute__(self, concern), name)

    def _put(self, name, value):
        """Set a flat field during construction (its concern replaced by a copy)."""
        concern = FIELD_CONCERN[name]
        object.__setattr__(self, concern, dataclasses.replace(getattr(self, concern), **{name: value}))

    def _validate(self):
        _choice("algorithm", self.algo, ALGOS)
        _choice("teacher", self.teacher, TEACHERS)
        _choice("preset", self.preset, PRESETS)
        if self.do_rule is not None:
            _choice("do_rule", self.do_rule, DO_RULES)
        if self.jcom == "shared" and self.jcom_target is None:
            self._put("jcom_target", "td")  # a shared Q's J_com is its own TD, whatever the preset's head takes
        for name, value in preset_fields(self.preset, self.algo, self.do_rule).items():
            if getattr(self, name) is None:
                self._put(name, value)
        self._check_6b()
        t = T.index(self.task)
        if T.CHILDREN[t, 0] < 0:
            with_tree = [n for i, n in enumerate(T.NAMES) if T.CHILDREN[i, 0] >= 0]
            raise ValueError(f"main task {self.task!r} has no subtask tree; allowed: {', '.join(with_tree)}")
        _choice("layout distribution", self.layout, ("train", "shifted"))
        _positive_int("n_worlds", self.n_worlds)
        for name in ("episode_cap", "decision_cap", "exec_cap", "bank_size"):
            _positive_int(name, getattr(self, name), allow_none=True)
        if self.exec_cap_scale is not None:
            k = _number("exec_cap_scale", self.exec_cap_scale)
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"exec_cap_scale must be None or a finite number > 0, got {k!r}")
        if isinstance(self.known, str):
            raise ValueError(f"known must be a sequence of task names, not the string {self.known!r}")
        if self.known is not None:
            try:
                self._put("known", tuple(self.known))
            except TypeError:
                raise ValueError(f"known must be a sequence of task names, got {self.known!r}") from None
            for k in self.known:
                T.index(k)
        for name in ("rho_rate", "rho_floor", "replay_ratio", "frl_eps_start", "frl_eps_end", "frl_eps_fraction"):
            _number(name, getattr(self, name))
        if not (0.0 < self.rho_rate <= 1.0):
            raise ValueError(f"rho_rate must lie in (0, 1], got {self.rho_rate}")
        if not (self.rho_floor > 0.0 and math.isfinite(self.rho_floor)):
            raise ValueError(f"rho_floor must be a positive finite number, got {self.rho_floor}")
        for name in ("budget", "seeds", "batch_size", "replay_capacity", "chunk", "target_every",
                     "eval_every", "eval_layouts", "heldout_states"):
            _positive_int(name, getattr(self, name))
        if self.seeds > MAX_LANES:
            raise ValueError(f"seeds must be at most {MAX_LANES:,} (the lanes of one program, each with its own "
                             f"network, optimizer and replay), got {self.seeds:,}")
        if self.budget > 2 ** 31 - 1:
            raise ValueError(f"budget must be at most 2**31 - 1 requests (counted in int32), got {self.budget}")
        ls = self.learning_starts
        if isinstance(ls, bool) or not isinstance(ls, numbers.Integral) or ls < 0:
            raise ValueError(f"learning_starts must be an integer >= 0, got {ls!r}")
        es = self.eval_seed
        if isinstance(es, bool) or not isinstance(es, numbers.Integral) or not -2 ** 63 <= es < 2 ** 63:
            raise ValueError(f"eval_seed must be a 64-bit integer, got {es!r}")
        if self.batch_size > self.replay_capacity:
            raise ValueError(f"batch_size {self.batch_size} is larger than the replay ({self.replay_capacity} records)")
        if not (self.replay_ratio > 0 and math.isfinite(self.replay_ratio)):
            raise ValueError(f"replay_ratio must be a positive finite number, got {self.replay_ratio}")
        _choice("rho_rule", self.rho_rule, RHO_RULES)
        _choice("level_rule", self.level_rule, LEVEL_RULES)
        _choice("lane_map", self.lane_map, LANE_MAPS)
        _choice("idle_lanes", self.idle_lanes, IDLE_LANES)
        _choice("kernel_init", self.kernel_init, KERNEL_INITS)
        _choice("kernels", self.kernels, KERNELS)
        _positive_int("devices", self.devices, allow_none=True)
        if not (0 <= self.frl_eps_end <= self.frl_eps_start <= 1 and 0 < self.frl_eps_fraction <= 1):
            raise ValueError("frl epsilon schedule needs 0 <= end <= start <= 1 and 0 < fraction <= 1")
        every = self.redo_every
        if isinstance(every, bool) or not isinstance(every, numbers.Integral) or every < 0:
            raise ValueError(f"redo_every must be an integer >= 0 (updates between recycles; 0: never), got {every!r}")
        rt = _number("redo_threshold", self.redo_threshold)
        if not (0.0 <= rt < 1.0):
            raise ValueError(f"redo_threshold must lie in [0, 1) (a share of the layer's mean activation), got {rt!r}")

    def _check_6b(self):
        _choice("intention_input", self.intention_input, INTENTION_INPUTS)
        _choice("update_unit", self.update_unit, UPDATE_UNITS)
        _choice("margin_over", self.margin_over, MARGIN_OVER)
        _choice("success_head", self.success_head, SUCCESS_HEADS)
        _choice("norm", self.norm, NORMS)
        _choice("activation", self.activation, ACTIVATIONS)
        _choice("imitation_loss", self.imitation_loss, IMITATION_LOSSES)
        self._put("encoder", _encoder(self.encoder))
        if self.imitation_loss == "ce" and self.algo not in ("hil", "fil"):
            raise ValueError(f"imitation_loss 'ce' is only for hil and fil (SPEC 6b); {self.algo} keeps 'margin'")
        for name in ("beta", "beta_end"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a number in [0, 1], got {v!r}")
        if isinstance(self.beta_decay, bool) or not isinstance(self.beta_decay, (int, float)) \
                or not 0.0 < self.beta_decay <= 1.0:
            raise ValueError(f"beta_decay must be a fraction of the budget in (0, 1], got {self.beta_decay!r}")
        if not isinstance(self.td_corrected, bool):
            raise ValueError(f"td_corrected must be True or False, got {self.td_corrected!r}")
        _choice("exec_noops", self.exec_noops, EXEC_NOOPS)
        _choice("success_labels", self.success_labels, SUCCESS_LABELS)
        _choice("margin_push", self.margin_push, MARGIN_PUSHES)
        _choice("hindsight_judge", self.hindsight_judge, HINDSIGHT_JUDGES)
        if isinstance(self.own_episodes, bool) or not isinstance(self.own_episodes, (int, float)) \
                or not 0.0 <= self.own_episodes <= 1.0:
            raise ValueError(f"own_episodes must be a fraction of the episodes in [0, 1], got {self.own_episodes!r}")
        if self.own_episodes > 0 and self.algo == "frl":
            raise ValueError("own_episodes is for the learners that talk: frl's episodes are silent")
        _choice("own_mode", self.own_mode, OWN_MODES)
        if self.own_mode == "execute" and self.own_episodes > 0 and self.algo not in HAS_EXECUTIONS:
            raise ValueError(f"own_mode 'execute' makes the learner's own episodes executions of the main task: it "
                             f"needs a learner that executes ({', '.join(HAS_EXECUTIONS)}; got {self.algo!r}), or "
                             "own_episodes 0 (no own episodes) or own_mode 'talk'")
        if self.margin_push != "both" and self.algo != "ceil":
            raise ValueError(f"margin_push {self.margin_push!r} is only for ceil: {self.algo} has no TD term to set "
                             "the labels' values (its value must stay 'both')")
        self._check_decision_rule()
        if self.exec_noops != "imitate" and self.algo not in HAS_EXECUTIONS:
            raise ValueError(f"exec_noops {self.exec_noops!r} is only for {' and '.join(HAS_EXECUTIONS)}: "
                             f"{self.algo} writes no execution records (its value must stay 'imitate')")
        g = self.grad_clip
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not (g >= 0 and math.isfinite(g)):
            raise ValueError(f"grad_clip must be a finite number >= 0 (0: no clipping), got {g!r}")
        if self.batch_shares != "uniform":
            shares = _fractions("batch_shares", self.batch_shares, "'uniform' or ")
            self._put("batch_shares", shares)
            if self.algo not in HAS_EXECUTIONS and shares[0] != 1.0:
                raise ValueError(f"batch_shares of {self.algo} must be 'uniform' or (1, 0, 0): it writes "
                                 "no execution or outcome records")
        if self.replay_split is not None:
            split = _fractions("replay_split", self.replay_split)
            if self.batch_shares != "uniform":
                for share, frac, kind in zip(self.batch_shares, split, ("transition", "exec", "outcome")):
                    if share > 0 and frac == 0:
                        raise ValueError(f"replay_split holds no {kind} records but batch_shares samples them")
            self._put("replay_split", split)

    def _check_decision_rule(self):
        """SPEC 7c against section 6: the rule that takes [do] (the algorithm's own where not
        given) and where J_com lives (Q itself or a head of its own, with its TD bound and target)."""
        _choice("do_explore", self.do_explore, DO_EXPLORES)
        own_rule = ALGO_DO_RULE[self.algo]
        if self.do_rule is None:
            self._put("do_rule", own_rule)
        _choice("do_rule", self.do_rule, DO_RULES)
        allowed_rules = {"ceil": ("argmax", "gate"), "ahil": ("gate",)}.get(self.algo, ("none",))
        if self.do_rule not in allowed_rules:
            raise ValueError(f"do_rule {self.do_rule!r} is not for {self.algo}; allowed: {', '.join(allowed_rules)} "
                             "(ceil: 'argmax', SPEC 7c, or 'gate', SPEC 6's rule; ahil, the ablation, keeps 'gate'; "
                             "hil, fil and frl have no [do])")
        _choice("jcom", self.jcom, JCOMS)
        if self.jcom == "head" and (self.algo, self.do_rule) != ("ceil", "argmax"):
            raise ValueError(f"jcom 'head' is only for ceil with do_rule 'argmax' (its Q_com decides [do]); "
                             f"this is {self.algo} with do_rule {self.do_rule!r}: set jcom 'shared' and "
                             "jcom_target 'td' (what a Config built afresh with this rule takes)")
        _choice("jcom_bound", self.jcom_bound, JCOM_BOUNDS)
        if self.jcom_bound != "none" and self.jcom != "head":
            raise ValueError(f"jcom_bound {self.jcom_bound!r} bounds the TD target of J_com's own head: it needs "
                             f"jcom 'head' (got {self.jcom!r})")
        _choice("jcom_target", self.jcom_target, JCOM_TARGETS)
        if self.jcom_target != "td" and self.jcom != "head":
            raise ValueError(f"jcom_target {self.jcom_target!r} is the target of J_com's own head: it needs "
                             f"jcom 'head' (got {self.jcom!r})")
        if self.jcom_target == "mc" and self.jcom_bound != "none":
            raise ValueError(f"jcom_bound {self.jcom_bound!r} bounds a TD bootstrap, and jcom_target 'mc' has none: "
                             "use jcom_bound 'none' with it, or jcom_target 'td'")

    preset_fields = staticmethod(preset_fields)

    def given(self) -> dict:
        """{field: value} of the flat fields this configuration was given (not resolved by its
        preset, its rule or the defaults): what ``replace`` starts from."""
        return dict(self._given)

    def as_dict(self) -> dict:
        """Every flat field and its value (what a run's config.json holds)."""
        return {name: getattr(self, name) for name in FIELDS}

    @property
    def replay_segments(self) -> tuple[int, int, int]:
        """Records held for each kind (transition, exec, outcome); every kind keeps >= 1 slot."""
        split = self.replay_split or ((0.5, 0.4, 0.1) if self.algo in HAS_EXECUTIONS else (1.0, 0.0, 0.0))
        x = max(1, int(self.replay_capacity * split[1]))
        o = max(1, int(self.replay_capacity * split[2]))
        return max(1, self.replay_capacity - x - o), x, o

    def beta_at(self, requests) -> np.ndarray:
        """The follow-the-teacher probability after ``requests`` (array) requests of a learner."""
        frac = np.clip(np.asarray(requests, np.float64) / (self.beta_decay * self.budget), 0.0, 1.0)
        return (self.beta + frac * (self.beta_end - self.beta)).astype(np.float32)

    @property
    def task_id(self) -> int:
        return T.index(self.task)

    @property
    def known_tasks(self) -> tuple[str, ...]:
        return DEFAULT_KNOWN if self.known is None else self.known

    @property
    def layout_params(self) -> W.LayoutParams:
        return W.layout_params(self.layout)

    def replace(self, **kw) -> "Config":
        """This configuration built again from the fields it was given, with flat fields (or
        whole sub-configurations) of ``kw`` replacing some (a field given None: the preset's
        again), validated again.  The fields a preset resolved are resolved afresh, so
        ``replace(do_rule="gate")`` on ceil takes the fields of that rule and
        ``replace(algo="hil")`` hil's."""
        given = self.given()
        for k, v in kw.items():
            if k in CONCERNS:
                for f in dataclasses.fields(CONCERNS[k]):
                    given.pop(f.name, None)
                if v is not None:
                    given |= {f.name: getattr(v, f.name) for f in dataclasses.fields(v) if getattr(v, f.name) is not None}
            elif k != "preset":
                given[k] = v
        return Config(preset=kw.get("preset", self.preset), **{k: v for k, v in given.items() if v is not None})

    def values(self, **kw) -> "Values":
        """This configuration's Values (its preset's for its algorithm, ``preset_values``), with
        ``kw`` overriding some; the one way to get a run's values."""
        return Values.make(**(preset_values(self.preset, self.algo) | kw))


def as_written(x) -> float:
    """The shortest decimal float that reads back as the float32 of ``x`` (a value as written)."""
    return float(str(np.float32(x)))


def same_float32(a, b) -> bool:
    """Whether two numbers are one float32 (a saved value, written as a decimal or as float32
    noise, against one given now)."""
    return a is not None and b is not None and np.float32(a) == np.float32(b)


@struct.dataclass
class Values:
    """Sweepable numbers (a pytree of float32 scalars, so they can be vmapped).

    cost_correct / cost_wrong: an instructive request on a correct / wrong decision;
    cost_evaluate: an evaluative request (one per ended execution); lr: Adam's learning rate;
    gamma: discount; margin: the max-margin lambda; eps_talk / eps_exec: epsilon-greedy rates when
    talking / executing; eps_do: chance to take [do] anyway where it is legal; tau: the
    execution classifier's threshold on sigmoid(success logit) (ceil's mask, ahil's gate); td_weight: the weight of the TD term in the fused loss (SPEC 6b: the
    relative weight of J_com; 1 is SPEC 6's plain sum); si_weight / success_weight: the
    weights of the self-imitation and success-head terms (1 is SPEC 6's plain sum).  No field has
    a default: ``Config.values()`` gives a run's (the preset table's, ``preset_values``), and
    ``Values.make`` checks a complete set."""

    cost_correct: jnp.ndarray
    cost_wrong: jnp.ndarray
    cost_evaluate: jnp.ndarray
    lr: jnp.ndarray
    gamma: jnp.ndarray
    margin: jnp.ndarray
    eps_talk: jnp.ndarray
    eps_exec: jnp.ndarray
    eps_do: jnp.ndarray
    tau: jnp.ndarray
    td_weight: jnp.ndarray
    si_weight: jnp.ndarray
    success_weight: jnp.ndarray

    def as_dict(self) -> dict:
        """{name: float} of a scalar Values, each the shortest decimal that reads back as its
        float32 (0.01, not 0.009999999776482582): how config.json and summaries print them."""
        return {f.name: as_written(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def make(cls, **kw) -> "Values":
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = set(kw) - set(fields)
        if unknown:
            raise ValueError(f"unknown values {sorted(unknown)}; allowed: {', '.join(sorted(fields))}")
        missing = [k for k in fields if k not in kw]
        if missing:
            raise ValueError(f"Values.make needs every value, missing {', '.join(missing)}; a run's values come "
                             f"from its configuration: Config(...).values(name=value, ...)")
        for k, v in kw.items():
            try:
                x = float(v)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"{k} must be a number, got {v!r}") from None
            with np.errstate(over="ignore", under="ignore"):
                v = kw[k] = float(np.float32(x))  # checked as it is stored
            if not math.isfinite(v):
                raise ValueError(f"{k} must be finite (as a float32), got {x}")
            if k.startswith("cost_") and float(v) < 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
            if k in ("eps_talk", "eps_exec", "eps_do", "tau", "gamma") and not 0 <= float(v) <= 1:
                raise ValueError(f"{k} must lie in [0, 1], got {v}")
            if k == "lr" and float(v) <= 0:
                raise ValueError(f"lr must be > 0, got {v}")
            if k in ("td_weight", "si_weight", "success_weight") and float(v) < 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
        return cls(**{k: jnp.float32(kw[k]) for k in fields})


def setting_config(setting: str, **fields) -> Config:
    """The Config of a run of ``setting`` (SETTINGS) with ``fields`` given: a field left out or
    None takes the setting's default (SETTING_DEFAULTS), else Config's; eval_every left out is the
    setting's but at most a tenth of the budget (at least 1).  What experiments/run.py builds for
    the same options, and what the figures' labels compare a run with."""
    _choice("setting", setting, SETTINGS)
    given = {k: v for k, v in fields.items() if v is not None}
    defaults = SETTING_DEFAULTS[setting]
    budget = given.get("budget", defaults.get("budget", DEFAULTS["budget"]))
    if "eval_every" not in given and isinstance(budget, int) and not isinstance(budget, bool):
        given["eval_every"] = min(defaults.get("eval_every", DEFAULTS["eval_every"]), max(budget // 10, 1))
    return Config(**({k: v for k, v in defaults.items()} | given))
