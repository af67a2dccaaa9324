"""The decision space U (SPEC 4): what a learner can utter at one micro-step.

30 decisions: the 19 tasks (0..18), the 9 primitives (PRIM0..PRIM0+8 = 19..27), [do] (28) and
[done] (29).  Masks over U are bool [30] numpy arrays.
"""
from __future__ import annotations

import numpy as np

from . import rules as R
from . import tasks as T

N_DECISIONS = T.N_TASKS + R.N_ACTIONS + 2  # 30
PRIM0 = T.N_TASKS  # 19
DO = PRIM0 + R.N_ACTIONS  # 28
DONE = DO + 1  # 29
DECISION_NAMES = T.NAMES + R.ACTIONS + ("[do]", "[done]")
DEPTH = T.MAX_DEPTH  # 8: the intention stack's capacity

_ids = np.arange(N_DECISIONS)
TASKS = _ids < T.N_TASKS
PRIMITIVES = (_ids >= PRIM0) & (_ids < DO)
IS_DO = _ids == DO
IS_DONE = _ids == DONE
NOT_DO = ~IS_DO  # every decision but [do]: what Q-greedy choices range over
