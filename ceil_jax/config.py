"""Configuration: ``Config`` (static: whatever changes the compiled program) and ``Values``
(a pytree of sweepable numbers).  Everything is validated at construction time, before any jit.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from flax import struct

from . import tasks as T
from . import world as W

ALGOS = ("ceil", "ahil", "hil", "fil", "frl")
# The paper's learning rates (P): 5e-5 for ceil and ahil, 1e-4 for the imitation baselines;
# frl is not given one and uses 1e-4 as well.
DEFAULT_LR = {"ceil": 5e-5, "ahil": 5e-5, "hil": 1e-4, "fil": 1e-4, "frl": 1e-4}
LANE_MAPS = ("unroll", "vmap")
# Kernel initialisers of the Q-network (the SPEC leaves initialisation open; flax's default first).
KERNEL_INITS = ("lecun_normal", "lecun_uniform", "he_normal", "he_uniform", "glorot_normal", "glorot_uniform")
TEACHERS = ("top_down", "language", "performance")
FOLLOWS = ("learner", "teacher")

# Learn-from-scratch starts with the bake_pork tree plus get_iron, a plausible wrong utterance.
DEFAULT_KNOWN = tuple(T.NAMES[t] for t in T.subtree("bake_pork")) + ("get_iron",)


def _choice(label, value, allowed):
    if value not in allowed:
        raise ValueError(f"unknown {label} {value!r}; allowed: {', '.join(allowed)}")


def _positive_int(label, value, allow_none=False):
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{label} must be a positive integer{' or None' if allow_none else ''}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Config:
    """Static configuration of a learner-teacher system (hashable; changes recompile).

    Protocol fields (SPEC 4-5):
      algo, teacher, follow: see ALGOS, TEACHERS, FOLLOWS.
      task: main task name (must have a subtask tree); layout: 'train' or 'shifted' for training
        episodes (evaluation always uses the 'eval' key stream of the same distribution).
      n_worlds: conversations per learner advancing in lock step.
      episode_cap / decision_cap / exec_cap: primitive steps per episode (None: 4x the expert's mean
        for the main task), decisions per episode (None: 2x the primitive cap), primitive steps per
        execution (None: what is left of the episode's).
      bank_size: fresh layouts held for auto-reset, regenerated between chunks (None: 4 * n_worlds).
      known: task names the learner knows at the start (None: the bake_pork tree + get_iron).
      rho_rate: the performance teacher's moving-average rate; rho_floor: added to rho when sampling.
    """

    algo: str = "ceil"
    teacher: str = "top_down"
    follow: str = "learner"
    task: str = "bake_pork"
    layout: str = "train"
    n_worlds: int = 64
    episode_cap: int | None = None
    decision_cap: int | None = None
    exec_cap: int | None = None
    bank_size: int | None = None
    known: tuple[str, ...] | None = None
    rho_rate: float = 0.01
    rho_floor: float = 0.01
    # Learner and trainer fields (SPEC 6):
    #   budget: feedback requests per learner; seeds: independent learners in one program;
    #   batch_size: records per update; replay_capacity: records per learner;
    #   chunk: micro-steps per jitted acting chunk; replay_ratio: gradient samples per micro-step;
    #   learning_starts: records in the replay before the first update; target_every: updates
    #   between hard target-network copies; eval_every: requests between evaluations;
    #   eval_layouts / eval_seed: the fixed set of unseen evaluation layouts;
    #   lane_map: how learners (seeds x swept values) share the network's convolutions:
    #   'unroll' (one convolution per learner inside the compiled program) or 'vmap'
    #   (batched weights; measured 2-3x slower on XLA:CPU, see README);
    #   frl_eps_*: frl's epsilon decays from start to end over the first fraction of the budget;
    #   kernel_init: the Q-network's kernel initialiser (KERNEL_INITS; the success head's bias
    #   starts at -3 whatever it is).
    budget: int = 100_000
    seeds: int = 1
    batch_size: int = 128
    replay_capacity: int = 1_000_000
    chunk: int = 32
    replay_ratio: float = 2.0
    learning_starts: int = 1_000
    target_every: int = 1_000
    eval_every: int = 20_000
    eval_layouts: int = 100
    eval_seed: int = 0
    lane_map: str = "unroll"
    frl_eps_start: float = 1.0
    frl_eps_end: float = 0.05
    frl_eps_fraction: float = 0.1
    kernel_init: str = "lecun_normal"

    def __post_init__(self):
        _choice("algorithm", self.algo, ALGOS)
        _choice("teacher", self.teacher, TEACHERS)
        _choice("follow option", self.follow, FOLLOWS)
        t = T.index(self.task)
        if T.CHILDREN[t, 0] < 0:
            with_tree = [n for i, n in enumerate(T.NAMES) if T.CHILDREN[i, 0] >= 0]
            raise ValueError(f"main task {self.task!r} has no subtask tree; allowed: {', '.join(with_tree)}")
        _choice("layout distribution", self.layout, ("train", "shifted"))
        _positive_int("n_worlds", self.n_worlds)
        for name in ("episode_cap", "decision_cap", "exec_cap", "bank_size"):
            _positive_int(name, getattr(self, name), allow_none=True)
        if isinstance(self.known, str):
            raise ValueError(f"known must be a sequence of task names, not the string {self.known!r}")
        if self.known is not None:
            object.__setattr__(self, "known", tuple(self.known))
            for k in self.known:
                T.index(k)
        if not (0.0 < self.rho_rate <= 1.0):
            raise ValueError(f"rho_rate must lie in (0, 1], got {self.rho_rate}")
        if not (self.rho_floor > 0.0 and math.isfinite(self.rho_floor)):
            raise ValueError(f"rho_floor must be a positive finite number, got {self.rho_floor}")
        for name in ("budget", "seeds", "batch_size", "replay_capacity", "chunk", "target_every",
                     "eval_every", "eval_layouts"):
            _positive_int(name, getattr(self, name))
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
        if self.batch_size > self.replay_capacity:
            raise ValueError(f"batch_size {self.batch_size} is larger than the replay ({self.replay_capacity} records)")
        if not (self.replay_ratio > 0 and math.isfinite(self.replay_ratio)):
            raise ValueError(f"replay_ratio must be a positive finite number, got {self.replay_ratio}")
        _choice("lane_map", self.lane_map, LANE_MAPS)
        _choice("kernel_init", self.kernel_init, KERNEL_INITS)
        if not (0 <= self.frl_eps_end <= self.frl_eps_start <= 1 and 0 < self.frl_eps_fraction <= 1):
            raise ValueError("frl epsilon schedule needs 0 <= end <= start <= 1 and 0 < fraction <= 1")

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
        return dataclasses.replace(self, **kw)

    def values(self, **kw) -> "Values":
        """Default Values for this algorithm (its paper learning rate), with overrides."""
        return Values.make(**({"lr": DEFAULT_LR[self.algo]} | kw))


@struct.dataclass
class Values:
    """Sweepable numbers (a pytree of float32 scalars, so they can be vmapped).

    cost_correct / cost_wrong: an instructive request on a correct / wrong decision;
    cost_evaluate: an evaluative request (one per ended execution); lr: Adam's learning rate;
    gamma: discount; margin: the max-margin lambda; eps_talk / eps_exec: epsilon-greedy rates when
    talking / executing; eps_do: chance to open the [do] gate anyway; tau: the gate's threshold
    on sigmoid(success logit)."""

    cost_correct: jnp.ndarray = np.float32(0.01)
    cost_wrong: jnp.ndarray = np.float32(0.05)
    cost_evaluate: jnp.ndarray = np.float32(0.2)
    lr: jnp.ndarray = np.float32(5e-5)
    gamma: jnp.ndarray = np.float32(0.99)
    margin: jnp.ndarray = np.float32(0.8)
    eps_talk: jnp.ndarray = np.float32(0.05)
    eps_exec: jnp.ndarray = np.float32(0.03)
    eps_do: jnp.ndarray = np.float32(0.03)
    tau: jnp.ndarray = np.float32(0.5)

    @classmethod
    def make(cls, **kw) -> "Values":
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(kw) - fields
        if unknown:
            raise ValueError(f"unknown values {sorted(unknown)}; allowed: {', '.join(sorted(fields))}")
        for k, v in kw.items():
            if not math.isfinite(float(v)):
                raise ValueError(f"{k} must be finite, got {v}")
            if k.startswith("cost_") and float(v) < 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
            if k in ("eps_talk", "eps_exec", "eps_do", "tau", "gamma") and not 0 <= float(v) <= 1:
                raise ValueError(f"{k} must lie in [0, 1], got {v}")
            if k == "lr" and float(v) <= 0:
                raise ValueError(f"lr must be > 0, got {v}")
        full = {f.name: float(f.default) for f in dataclasses.fields(cls)} | kw
        return cls(**{k: jnp.float32(v) for k, v in full.items()})
