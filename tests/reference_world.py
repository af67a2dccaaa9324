"""An independent plain-Python model of the Mining world's rules (SPEC section 1).

Written from the specification alone (docs/design.md, section 1), as a test oracle for ``ceil_jax.world``: no jax, no numpy and nothing
imported from ``ceil_jax``.  Every table is re-stated here by name, exactly as in the SPEC, so a
mistake in ``ceil_jax.rules`` cannot leak into the expectations.

Cell codes: 0 floor, 1..13 objects (tree .. furnace), 14 block (wall or rock), 15 water.
Actions: 0 UP (row - 1), 1 DOWN (row + 1), 2 LEFT (col - 1), 3 RIGHT (col + 1), 4 PICKUP,
5..8 USE_1..USE_4.  Any other action value is a complete no-op (the step counter included).
"""
from __future__ import annotations

SIZE = 10
FLOOR, BLOCK, WATER = 0, 14, 15

OBJECT_NAMES = [
    "tree", "stone", "grass", "pig", "cow", "coal", "iron", "silver", "gold", "diamond",
    "lumbershop", "workspace", "furnace",
]
CODE = {name: i + 1 for i, name in enumerate(OBJECT_NAMES)}  # tree -> 1 .. furnace -> 13

ITEM_NAMES = [
    "wood", "stone", "string", "stick", "arrow", "bow", "stone_pickaxe", "coal", "pork", "beef",
    "iron_ore", "iron", "iron_pickaxe", "silver_ore", "silver", "baked_pork", "baked_beef",
    "gold_ore", "diamond",
]
ITEM = {name: i for i, name in enumerate(ITEM_NAMES)}  # wood -> 0 .. diamond -> 18
N_ITEMS = 19

UP, DOWN, LEFT, RIGHT, PICKUP, USE_1, USE_2, USE_3, USE_4 = range(9)
N_ACTIONS = 9
MOVE_DELTA = {UP: (-1, 0), DOWN: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}

# SPEC 1 pickup table.  object name: (item given, tools that must be held and are kept,
#                                      items that must be held and are consumed)
PICKUP_RULES = {
    "tree": ("wood", [], []),
    "stone": ("stone", [], []),
    "grass": ("string", [], []),
    "pig": ("pork", ["bow"], ["arrow"]),
    "cow": ("beef", ["bow"], ["arrow"]),
    "coal": ("coal", ["stone_pickaxe"], []),
    "iron": ("iron_ore", ["stone_pickaxe"], []),
    "silver": ("silver_ore", ["iron_pickaxe"], []),
    "gold": ("gold_ore", ["iron_pickaxe"], []),
    "diamond": ("diamond", ["iron_pickaxe"], []),
}

# SPEC 1 recipe table.  (station name, k of USE_k): (items consumed, item produced)
RECIPE_RULES = {
    ("lumbershop", 1): (["wood"], "stick"),
    ("lumbershop", 2): (["wood", "stone"], "arrow"),
    ("lumbershop", 3): (["wood", "string"], "bow"),
    ("workspace", 1): (["stone", "stick"], "stone_pickaxe"),
    ("workspace", 2): (["iron", "stick"], "iron_pickaxe"),
    ("furnace", 1): (["pork", "coal"], "baked_pork"),
    ("furnace", 2): (["beef", "coal"], "baked_beef"),
    ("furnace", 3): (["iron_ore", "coal"], "iron"),
    ("furnace", 4): (["silver_ore", "coal"], "silver"),
}

# Observation planes: 0 agent, 1 block, 2 water, 3..15 objects 1..13.
N_PLANES = 16


def _name_of_code(code: int) -> str | None:
    """The object name of a cell code, or None for floor, block and water."""
    return OBJECT_NAMES[code - 1] if 1 <= code <= 13 else None


class RefWorld:
    """A mutable world: ``cells`` list[list[int]] 10x10, ``agent`` [row, col], ``inventory``
    list of 19 ints in 0..255, ``steps`` int."""

    def __init__(self, cells, agent, inventory=None, steps: int = 0):
        self.cells = [[int(v) for v in row] for row in cells]
        assert len(self.cells) == SIZE and all(len(r) == SIZE for r in self.cells)
        self.agent = [int(agent[0]), int(agent[1])]
        self.inventory = [int(v) for v in (inventory if inventory is not None else [0] * N_ITEMS)]
        assert len(self.inventory) == N_ITEMS
        self.steps = int(steps)

    def copy(self) -> "RefWorld":
        return RefWorld(self.cells, self.agent, self.inventory, self.steps)

    # -- helpers ---------------------------------------------------------------------------------
    def _count(self, item: str) -> int:
        return self.inventory[ITEM[item]]

    def _add(self, item: str, n: int) -> None:
        i = ITEM[item]
        self.inventory[i] = max(0, min(255, self.inventory[i] + n))

    # -- dynamics --------------------------------------------------------------------------------
    def step(self, action: int) -> "RefWorld":
        """Apply ``action`` in place (and return self)."""
        action = int(action)
        if not 0 <= action < N_ACTIONS:
            return self  # complete no-op
        self.steps += 1
        r, c = self.agent
        if action in MOVE_DELTA:
            dr, dc = MOVE_DELTA[action]
            nr, nc = r + dr, c + dc
            inside = 0 <= nr < SIZE and 0 <= nc < SIZE
            if inside and self.cells[nr][nc] not in (BLOCK, WATER):
                self.agent = [nr, nc]
            return self
        name = _name_of_code(self.cells[r][c])
        if name is None:
            return self
        if action == PICKUP:
            if name not in PICKUP_RULES:
                return self  # stations cannot be picked up
            gives, kept, consumed = PICKUP_RULES[name]
            if all(self._count(t) >= 1 for t in kept) and all(self._count(t) >= 1 for t in consumed):
                for t in consumed:
                    self._add(t, -1)
                self._add(gives, +1)
                self.cells[r][c] = FLOOR
            return self
        k = action - PICKUP  # USE_k
        rule = RECIPE_RULES.get((name, k))
        if rule is None:
            return self
        consumed, produced = rule
        if all(self._count(t) >= 1 for t in consumed):
            for t in consumed:
                self._add(t, -1)
            self._add(produced, +1)
        return self

    # -- observation -----------------------------------------------------------------------------
    def observe(self):
        """(grid, inventory): grid a [10][10][16] nested list of 0/1, inventory a list of 19."""
        return observe(self.cells, self.agent), list(self.inventory)


def observe_bytes(cells, agent) -> bytes:
    """The observation planes as 1600 bytes in row-major [row][col][plane] order (0 or 1 each).

    Plane 0 agent, 1 block (wall or rock), 2 water, 2 + k object k (k = 1..13); floor has no plane.
    """
    flat = bytearray(SIZE * SIZE * N_PLANES)
    for r in range(SIZE):
        row = cells[r]
        for c in range(SIZE):
            v = int(row[c])
            if v == BLOCK:
                plane = 1
            elif v == WATER:
                plane = 2
            elif 1 <= v <= 13:
                plane = 2 + v
            else:
                continue
            flat[(r * SIZE + c) * N_PLANES + plane] = 1
    flat[(int(agent[0]) * SIZE + int(agent[1])) * N_PLANES + 0] = 1
    return bytes(flat)


def observe(cells, agent):
    """The [10][10][16] binary planes (nested lists) of a code map and agent position."""
    flat = observe_bytes(cells, agent)
    return [[list(flat[(r * SIZE + c) * N_PLANES:(r * SIZE + c + 1) * N_PLANES]) for c in range(SIZE)]
            for r in range(SIZE)]
