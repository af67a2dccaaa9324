"""The Mining world's vocabulary and rules as data (SPEC 1).

Everything here is a plain constant (Python tuples and NumPy tables); ``world`` turns the tables
into device arrays.  Indices are stable API: later modules, replays and checkpoints rely on them.
"""
from __future__ import annotations

import numpy as np

# --- Grid ---------------------------------------------------------------------------------------
SIZE = 10  # the grid is SIZE x SIZE; the outer ring is wall
INTERIOR = SIZE - 2  # walkable interior is INTERIOR x INTERIOR
N_INTERIOR = INTERIOR * INTERIOR  # 64

# --- Cell codes of the compact map (uint8 [10, 10]) ---------------------------------------------
# 0 empty floor, 1..13 an object on floor, 14 block (wall or rock), 15 water.
EMPTY = 0
OBJECTS = (
    "tree", "stone", "grass", "pig", "cow", "coal", "iron", "silver", "gold", "diamond",
    "lumbershop", "workspace", "furnace",
)
N_OBJECTS = len(OBJECTS)  # 13, object ids 1..13
OBJECT_ID = {name: i + 1 for i, name in enumerate(OBJECTS)}
STATIONS = (OBJECT_ID["lumbershop"], OBJECT_ID["workspace"], OBJECT_ID["furnace"])
BLOCK = 14
WATER = 15
N_CODES = 16

# --- Inventory ----------------------------------------------------------------------------------
ITEMS = (
    "wood", "stone", "string", "stick", "arrow", "bow", "stone_pickaxe", "coal", "pork", "beef",
    "iron_ore", "iron", "iron_pickaxe", "silver_ore", "silver", "baked_pork", "baked_beef",
    "gold_ore", "diamond",
)
N_ITEMS = len(ITEMS)  # 19
ITEM_ID = {name: i for i, name in enumerate(ITEMS)}
TOOLS = ("bow", "stone_pickaxe", "iron_pickaxe")  # kept when used
IS_TOOL = np.array([name in TOOLS for name in ITEMS], dtype=bool)

# --- Primitive actions --------------------------------------------------------------------------
ACTIONS = ("UP", "DOWN", "LEFT", "RIGHT", "PICKUP", "USE_1", "USE_2", "USE_3", "USE_4")
N_ACTIONS = len(ACTIONS)  # 9
ACTION_ID = {name: i for i, name in enumerate(ACTIONS)}
UP, DOWN, LEFT, RIGHT, PICKUP = 0, 1, 2, 3, 4
MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int32)  # (drow, dcol) of UP..RIGHT
# An interaction is PICKUP (slot 0) or USE_k (slot k); slot = action - PICKUP.
N_INTERACTIONS = 5

# --- Pickups and recipes (SPEC 1 tables), written as in the SPEC --------------------------------
# object: (item given, tools kept, items consumed)
PICKUPS = {
    "tree": ("wood", (), ()),
    "stone": ("stone", (), ()),
    "grass": ("string", (), ()),
    "pig": ("pork", ("bow",), ("arrow",)),
    "cow": ("beef", ("bow",), ("arrow",)),
    "coal": ("coal", ("stone_pickaxe",), ()),
    "iron": ("iron_ore", ("stone_pickaxe",), ()),
    "silver": ("silver_ore", ("iron_pickaxe",), ()),
    "gold": ("gold_ore", ("iron_pickaxe",), ()),
    "diamond": ("diamond", ("iron_pickaxe",), ()),
}
# (station, USE_k): (items consumed, item produced)
RECIPES = {
    ("lumbershop", 1): (("wood",), "stick"),
    ("lumbershop", 2): (("wood", "stone"), "arrow"),
    ("lumbershop", 3): (("wood", "string"), "bow"),
    ("workspace", 1): (("stone", "stick"), "stone_pickaxe"),
    ("workspace", 2): (("iron", "stick"), "iron_pickaxe"),
    ("furnace", 1): (("pork", "coal"), "baked_pork"),
    ("furnace", 2): (("beef", "coal"), "baked_beef"),
    ("furnace", 3): (("iron_ore", "coal"), "iron"),
    ("furnace", 4): (("silver_ore", "coal"), "silver"),
}


def _interaction_tables():
    """Dense tables over (cell code 0..15, interaction 0..4).

    ``require[c, k, j]``: count of item j needed; ``delta[c, k, j]``: change of item j;
    ``remove[c, k]``: the object leaves the map; ``valid[c, k]``: the interaction exists.
    """
    require = np.zeros((N_CODES, N_INTERACTIONS, N_ITEMS), np.int32)
    delta = np.zeros((N_CODES, N_INTERACTIONS, N_ITEMS), np.int32)
    remove = np.zeros((N_CODES, N_INTERACTIONS), bool)
    valid = np.zeros((N_CODES, N_INTERACTIONS), bool)
    for obj, (gives, kept, consumed) in PICKUPS.items():
        c = OBJECT_ID[obj]
        valid[c, 0] = remove[c, 0] = True
        for t in kept:
            require[c, 0, ITEM_ID[t]] += 1
        for t in consumed:
            require[c, 0, ITEM_ID[t]] += 1
            delta[c, 0, ITEM_ID[t]] -= 1
        delta[c, 0, ITEM_ID[gives]] += 1
    for (station, k), (consumed, produced) in RECIPES.items():
        c = OBJECT_ID[station]
        valid[c, k] = True
        for t in consumed:
            require[c, k, ITEM_ID[t]] += 1
            delta[c, k, ITEM_ID[t]] -= 1
        delta[c, k, ITEM_ID[produced]] += 1
    return require, delta, remove, valid


INTERACT_REQUIRE, INTERACT_DELTA, INTERACT_REMOVE, INTERACT_VALID = _interaction_tables()

# --- Distractor ranges (SPEC 1, step 3) ---------------------------------------------------------
DISTRACTOR_MAX = {
    "tree": 3, "stone": 3, "grass": 2, "pig": 1, "cow": 1, "coal": 1, "iron": 1, "silver": 1,
    "gold": 1, "diamond": 2,
}
