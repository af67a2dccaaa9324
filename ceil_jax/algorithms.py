"""The five algorithms as data (SPEC 6 table): one row each, saying what its learner may utter,
whether [do] is gated, what its teacher answers with, and which loss terms it trains."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .decisions import IS_DO, IS_DONE, N_DECISIONS, PRIMITIVES, TASKS


class Terms(NamedTuple):
    """Which loss terms an algorithm trains."""

    td: bool
    margin: bool
    self_imitation: bool
    success: bool


class Algorithm(NamedTuple):
    """talk / execute: bool [30] decisions legal when talking / inside an execution (task entries
    are further limited to known tasks); gated: [do] exists and is gated by the success head;
    teacher_tasks: the teacher may answer with tasks (fil's teacher answers with a* only);
    silent: no talking at all: each episode is one silent execution of primitives from the root,
    with one reward request per primitive and a sparse reward (frl); terms: the loss terms."""

    talk: np.ndarray
    execute: np.ndarray
    gated: bool
    teacher_tasks: bool
    silent: bool
    terms: Terms


_HIER = TASKS | PRIMITIVES | IS_DONE
_FLAT = PRIMITIVES | IS_DONE
ALGORITHMS = {
    "ceil": Algorithm(_HIER | IS_DO, _HIER, True, True, False, Terms(True, True, True, True)),
    "ahil": Algorithm(_HIER | IS_DO, _HIER, True, True, False, Terms(False, True, True, True)),
    "hil": Algorithm(_HIER, _HIER, False, True, False, Terms(False, True, False, False)),
    "fil": Algorithm(_FLAT, _FLAT, False, False, False, Terms(False, True, False, False)),
    "frl": Algorithm(np.zeros(N_DECISIONS, bool), PRIMITIVES, False, False, True, Terms(True, False, False, False)),
}
