"""The observation planes (SPEC 1) on hand-built states: what each plane holds, that they follow
the agent and objects removed.  Expectations are literals from the SPEC tables."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# the SPEC's literal vocabulary and hand-built states
from world_vocab import (BLOCK, BOW, COAL, DIAMOND_OBJ, FURNACE, LUMBERSHOP, PICKUP, PIG, RIGHT, TREE, WATER,
                         WOOD, inv_array, make_state, observe, step)


# --- Observation --------------------------------------------------------------------------------

def test_observe_planes_on_a_hand_built_state():
    """Plane 0 agent, 1 block, 2 water, 3..15 objects 1..13; floor cells have no plane set."""
    objects = {(2, 3): TREE, (3, 3): BLOCK, (4, 7): WATER, (6, 2): FURNACE, (7, 7): DIAMOND_OBJ,
               (5, 5): PIG, (1, 8): LUMBERSHOP}
    s = make_state(objects, agent=(5, 5), inv={COAL: 4, BOW: 1})
    obs = observe(s)
    g = np.asarray(obs.grid)
    assert g.shape == (10, 10, 16) and obs.grid.dtype == jnp.uint8
    np.testing.assert_array_equal(np.asarray(obs.inventory), inv_array({COAL: 4, BOW: 1}))

    def on(r, c):
        return sorted(np.flatnonzero(g[r, c]).tolist())

    assert on(2, 3) == [3]          # tree (code 1) -> plane 3
    assert on(3, 3) == [1]          # interior rock -> block plane
    assert on(4, 7) == [2]          # water
    assert on(6, 2) == [15]         # furnace (code 13) -> plane 15
    assert on(7, 7) == [12]         # diamond (code 10) -> plane 12
    assert on(1, 8) == [13]         # lumbershop (code 11) -> plane 13
    assert on(5, 5) == [0, 6]       # agent standing on a pig (code 4) -> planes 0 and 6
    assert on(4, 4) == []           # floor
    assert on(0, 0) == [1] and on(9, 4) == [1] and on(3, 0) == [1]  # wall ring is block
    assert g[..., 0].sum() == 1     # exactly one agent cell
    assert g[..., 1].sum() == 36 + 1  # 36 ring cells + 1 rock
    assert g[..., 2].sum() == 1
    assert g[..., 3:].sum() == 5    # five objects: tree, furnace, diamond, pig, lumbershop
    assert set(np.unique(g).tolist()) == {0, 1}


def test_observe_follows_the_agent_and_removed_objects():
    """After walking onto a tree and picking it up, its plane clears and the agent plane moves."""
    s = make_state({(4, 5): TREE})
    s = step(step(s, RIGHT), PICKUP)
    g = np.asarray(observe(s).grid)
    assert g[4, 5].tolist() == [1] + [0] * 15
    assert g[4, 4].sum() == 0
    assert g[..., 3].sum() == 0
    assert np.asarray(observe(s).inventory)[WOOD] == 1
