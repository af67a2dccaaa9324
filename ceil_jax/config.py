"""Configuration: ``Config`` (static: whatever changes the compiled program) and ``Values``
(a pytree of sweepable numbers).  Everything is validated at construction time, before any jit.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
from flax import struct

from . import tasks as T
from . import world as W

ALGOS = ("ceil", "ahil", "hil", "fil", "frl")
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
        if self.known is not None:
            object.__setattr__(self, "known", tuple(self.known))
            for k in self.known:
                T.index(k)
        if not (0.0 < self.rho_rate <= 1.0):
            raise ValueError(f"rho_rate must lie in (0, 1], got {self.rho_rate}")
        if not (self.rho_floor > 0.0 and math.isfinite(self.rho_floor)):
            raise ValueError(f"rho_floor must be a positive finite number, got {self.rho_floor}")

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


@struct.dataclass
class Values:
    """Sweepable numbers (a pytree of float32 scalars, so they can be vmapped).

    cost_correct / cost_wrong: an instructive request on a correct / wrong decision;
    cost_evaluate: an evaluative request (one per ended execution)."""

    cost_correct: jnp.ndarray = 0.01
    cost_wrong: jnp.ndarray = 0.05
    cost_evaluate: jnp.ndarray = 0.2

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
        full = {f.name: f.default for f in dataclasses.fields(cls)} | kw
        return cls(**{k: jnp.float32(v) for k, v in full.items()})
