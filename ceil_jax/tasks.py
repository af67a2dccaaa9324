"""The 19 tasks (intentions) as data, and what each needs from a layout (SPEC 2).

A task has a product item, an own step (object or station to act on, and the primitive that
completes it) and up to two ordered children.  The object counts a main task needs are derived
here by running the expert's chain walk symbolically over the rule tables (no map, no movement),
so they are never typed in.
"""
from __future__ import annotations

import numpy as np

from . import rules as R

# name: (product, own object, own action, children)
_TABLE = (
    ("get_wood", "wood", "tree", "PICKUP", ()),
    ("get_stone", "stone", "stone", "PICKUP", ()),
    ("get_string", "string", "grass", "PICKUP", ()),
    ("make_stick", "stick", "lumbershop", "USE_1", ("get_wood",)),
    ("make_arrow", "arrow", "lumbershop", "USE_2", ("get_wood", "get_stone")),
    ("make_bow", "bow", "lumbershop", "USE_3", ("get_wood", "get_string")),
    ("make_stone_pickaxe", "stone_pickaxe", "workspace", "USE_1", ("get_stone", "make_stick")),
    ("get_coal", "coal", "coal", "PICKUP", ("make_stone_pickaxe",)),
    ("hit_pig", "pork", "pig", "PICKUP", ("make_arrow", "make_bow")),
    ("bake_pork", "baked_pork", "furnace", "USE_1", ("get_coal", "hit_pig")),
    ("hit_cow", "beef", "cow", "PICKUP", ("make_arrow", "make_bow")),
    ("bake_beef", "baked_beef", "furnace", "USE_2", ("get_coal", "hit_cow")),
    ("get_iron", "iron_ore", "iron", "PICKUP", ("make_stone_pickaxe",)),
    ("smelt_iron", "iron", "furnace", "USE_3", ("get_iron", "get_coal")),
    ("make_iron_pickaxe", "iron_pickaxe", "workspace", "USE_2", ("smelt_iron", "make_stick")),
    ("get_silver", "silver_ore", "silver", "PICKUP", ("make_iron_pickaxe",)),
    ("smelt_silver", "silver", "furnace", "USE_4", ("get_coal", "get_silver")),
    ("get_gold", "gold_ore", "gold", "PICKUP", ("make_iron_pickaxe",)),
    ("get_diamond", "diamond", "diamond", "PICKUP", ("make_iron_pickaxe",)),
)

NAMES: tuple[str, ...] = tuple(row[0] for row in _TABLE)
N_TASKS = len(NAMES)  # 19
MAX_CHILDREN = 2
MAX_DEPTH = 8  # bound of the valid-chain walk and of the intention stack
MAIN_TASKS = ("bake_pork", "bake_beef", "smelt_silver")


def index(name: str) -> int:
    """The id of task ``name``; ValueError names the allowed tasks."""
    try:
        return NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown task {name!r}; allowed: {', '.join(NAMES)}") from None


def resolve(task) -> int:
    """A task given by name or id, as a validated id."""
    if isinstance(task, str):
        return index(task)
    t = int(task)
    if not 0 <= t < N_TASKS:
        raise ValueError(f"task id {t} out of range; allowed 0..{N_TASKS - 1} ({', '.join(NAMES)})")
    return t


PRODUCT = np.array([R.ITEM_ID[row[1]] for row in _TABLE], np.int32)  # [19] item id
OWN_OBJECT = np.array([R.OBJECT_ID[row[2]] for row in _TABLE], np.int32)  # [19] cell code
OWN_ACTION = np.array([R.ACTION_ID[row[3]] for row in _TABLE], np.int32)  # [19] primitive
CHILDREN = np.full((N_TASKS, MAX_CHILDREN), -1, np.int32)  # [19, 2] ordered, -1 padded
for _t, _row in enumerate(_TABLE):
    for _k, _c in enumerate(_row[4]):
        CHILDREN[_t, _k] = NAMES.index(_c)


def subtree(task) -> tuple[int, ...]:
    """Ids of ``task`` and all its descendants, in pre-order."""
    out, todo = [], [resolve(task)]
    while todo:
        t = todo.pop(0)
        if t not in out:
            out.append(t)
            todo[:0] = [int(c) for c in CHILDREN[t] if c >= 0]
    return tuple(out)


def tree_distance(main) -> np.ndarray:
    """int32 [19]: each task's distance to the root of ``main``'s task tree (0 for ``main``, the
    shortest path where a task appears more than once), -1 for tasks outside the tree."""
    dist = np.full(N_TASKS, -1, np.int32)
    frontier, d = [resolve(main)], 0
    while frontier:
        nxt = []
        for t in frontier:
            if dist[t] < 0:
                dist[t] = d
                nxt += [int(c) for c in CHILDREN[t] if c >= 0]
        frontier, d = nxt, d + 1
    return dist


def tree_levels(main) -> np.ndarray:
    """int32 [19]: the utterance level of each task under ``main`` (SPEC 7b), 0 = I .. 3 = IV:
    distance 0 is IV, 1 III, 2 II; 3 or more and tasks outside the tree I."""
    dist = tree_distance(main)
    return np.where(dist >= 0, 3 - np.minimum(dist, 3), 0).astype(np.int32)


def chain_walk(inventory, task: int) -> tuple[list[int], int]:
    """NumPy version of the valid-chain walk (SPEC 3): (chain of task ids, deepest task).

    Walks ``task``'s children in order with a copy of the inventory; a met child's product is taken
    out of the copy unless it is a tool; the first unmet child joins the chain and the walk goes
    on inside it.  Used here to derive layout needs; ``oracle.valid_chain`` is the jitted one.
    """
    copy = np.array(inventory, np.int64)
    chain, cur = [], task
    for _ in range(MAX_DEPTH):
        unmet = -1
        for c in CHILDREN[cur]:
            if c < 0:
                continue
            p = PRODUCT[c]
            if copy[p] >= 1:
                if not R.IS_TOOL[p]:
                    copy[p] -= 1
            else:
                unmet = int(c)
                break
        if unmet < 0:
            break
        chain.append(unmet)
        cur = unmet
    return chain, cur


def _expert_needs(task: int) -> np.ndarray:
    """Object counts [14] (index = cell code) the top-down expert consumes to finish ``task``."""
    inv = np.zeros(R.N_ITEMS, np.int64)
    need = np.zeros(R.N_OBJECTS + 1, np.int32)
    for _ in range(1000):
        if inv[PRODUCT[task]] >= 1:
            return need
        _, deepest = chain_walk(inv, task)
        code, slot = OWN_OBJECT[deepest], OWN_ACTION[deepest] - R.PICKUP
        req = R.INTERACT_REQUIRE[code, slot]
        if not R.INTERACT_VALID[code, slot] or np.any(inv < req):
            raise AssertionError(f"expert stuck on {NAMES[deepest]} inside {NAMES[task]}")
        inv = inv + R.INTERACT_DELTA[code, slot]
        if R.INTERACT_REMOVE[code, slot]:
            need[code] += 1
    raise AssertionError(f"expert did not finish {NAMES[task]}")


# REQUIRED[t, code]: objects of each type a layout for main task t must hold (stations excluded).
REQUIRED = np.stack([_expert_needs(t) for t in range(N_TASKS)])  # [19, 14] int32
