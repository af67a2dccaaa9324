"""The Mining world's vocabulary (SPEC 1) typed out independently of ceil_jax.rules, and
hand-built states, for the scripted world tests (test_world_rules.py, test_observe.py)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import world

# --- Literal vocabulary (SPEC 1), typed out independently of ceil_jax.rules ---------------------
FLOOR, TREE, STONE_OBJ, GRASS, PIG, COW, COAL_OBJ, IRON_OBJ, SILVER_OBJ, GOLD, DIAMOND_OBJ = range(11)
LUMBERSHOP, WORKSPACE, FURNACE, BLOCK, WATER = 11, 12, 13, 14, 15

(WOOD, STONE, STRING, STICK, ARROW, BOW, STONE_PICKAXE, COAL, PORK, BEEF, IRON_ORE, IRON,
 IRON_PICKAXE, SILVER_ORE, SILVER, BAKED_PORK, BAKED_BEEF, GOLD_ORE, DIAMOND) = range(19)

UP, DOWN, LEFT, RIGHT, PICKUP, USE_1, USE_2, USE_3, USE_4 = range(9)

step = jax.jit(world.step)
observe = jax.jit(world.observe)

AGENT = (4, 4)  # default agent cell for single-cell scenarios


def make_state(objects=None, agent=AGENT, inv=None, steps=0, task=9) -> world.WorldState:
    """A WorldState: wall ring of 14, floor inside, ``objects`` {(r, c): code}, ``inv`` {slot: n}."""
    cells = np.zeros((10, 10), np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = BLOCK
    for (r, c), code in (objects or {}).items():
        cells[r, c] = code
    inventory = np.zeros(19, np.uint8)
    for slot, n in (inv or {}).items():
        inventory[slot] = n
    return world.WorldState(cells=jnp.asarray(cells, jnp.uint8), agent=jnp.asarray(agent, jnp.int32),
                            inventory=jnp.asarray(inventory, jnp.uint8), task=jnp.int32(task),
                            steps=jnp.int32(steps))


def inv_array(counts) -> np.ndarray:
    """An expected inventory [19] from {slot: n}."""
    out = np.zeros(19, np.int64)
    for slot, n in counts.items():
        out[slot] = n
    return out


def assert_state(s: world.WorldState, *, cells=None, agent=None, inv=None, steps=None, like=None):
    """Check fields of ``s``; ``like`` is a state whose unspecified fields must be unchanged."""
    if like is not None:
        cells = np.asarray(like.cells) if cells is None else cells
        agent = np.asarray(like.agent) if agent is None else agent
        inv = np.asarray(like.inventory) if inv is None else inv
        steps = int(like.steps) if steps is None else steps
        assert int(s.task) == int(like.task)
    if cells is not None:
        np.testing.assert_array_equal(np.asarray(s.cells), cells, err_msg="cells")
    if agent is not None:
        np.testing.assert_array_equal(np.asarray(s.agent), agent, err_msg="agent")
    if inv is not None:
        np.testing.assert_array_equal(np.asarray(s.inventory), inv, err_msg="inventory")
    if steps is not None:
        assert int(s.steps) == steps
    assert s.cells.dtype == jnp.uint8 and s.cells.shape == (10, 10)
    assert s.agent.dtype == jnp.int32 and s.agent.shape == (2,)
    assert s.inventory.dtype == jnp.uint8 and s.inventory.shape == (19,)
    assert s.steps.dtype == jnp.int32 and s.task.dtype == jnp.int32


def cells_with(objects) -> np.ndarray:
    """Expected code map: wall ring, floor, ``objects`` {(r, c): code}."""
    return np.asarray(make_state(objects).cells)
