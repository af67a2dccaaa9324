"""Scripted, hand-checked scenarios for the Mining world's rules (SPEC 1) on tiny built states.

Every expectation is a literal written from the SPEC tables (cell codes, item slots and action
numbers are typed out in world_vocab.py), never computed by the code under test.  ``step`` is always jitted.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import world

# the SPEC's literal vocabulary and hand-built states
from world_vocab import (AGENT, ARROW, BAKED_BEEF, BAKED_PORK, BEEF, BLOCK, BOW, COAL, COAL_OBJ, COW, DIAMOND,
                         DIAMOND_OBJ, DOWN, FLOOR, FURNACE, GOLD, GOLD_ORE, GRASS, IRON, IRON_OBJ, IRON_ORE,
                         IRON_PICKAXE, LEFT, LUMBERSHOP, PICKUP, PIG, PORK, RIGHT, SILVER, SILVER_OBJ,
                         SILVER_ORE, STICK, STONE, STONE_OBJ, STONE_PICKAXE, STRING, TREE, UP, USE_1, USE_2,
                         USE_3, USE_4, WATER, WOOD, WORKSPACE, assert_state, cells_with, inv_array,
                         make_state, step)


# --- Pickups ------------------------------------------------------------------------------------
# object code: (item given, tools kept, items consumed), from the SPEC table.
PICKUPS = {
    TREE: (WOOD, (), ()),
    STONE_OBJ: (STONE, (), ()),
    GRASS: (STRING, (), ()),
    PIG: (PORK, (BOW,), (ARROW,)),
    COW: (BEEF, (BOW,), (ARROW,)),
    COAL_OBJ: (COAL, (STONE_PICKAXE,), ()),
    IRON_OBJ: (IRON_ORE, (STONE_PICKAXE,), ()),
    SILVER_OBJ: (SILVER_ORE, (IRON_PICKAXE,), ()),
    GOLD: (GOLD_ORE, (IRON_PICKAXE,), ()),
    DIAMOND_OBJ: (DIAMOND, (IRON_PICKAXE,), ()),
}


@pytest.mark.parametrize("code", sorted(PICKUPS))
def test_pickup_with_needs_met_gives_item_keeps_tool_consumes_item_removes_object(code):
    """PICKUP on each pickable object, needs met: +1 item, tool kept, consumable -1, cell cleared."""
    gives, kept, consumed = PICKUPS[code]
    start = {t: 1 for t in kept} | {t: 2 for t in consumed} | {BAKED_BEEF: 7}  # an unrelated bystander
    s0 = make_state({AGENT: code, (2, 2): TREE}, inv=start)
    s1 = step(s0, PICKUP)
    want = {t: 1 for t in kept} | {t: 1 for t in consumed} | {BAKED_BEEF: 7, gives: 1}
    assert_state(s1, cells=cells_with({(2, 2): TREE}), agent=AGENT, inv=inv_array(want), steps=1)


def test_pickup_adds_to_existing_count_and_cell_is_then_empty():
    """A second tree adds to the wood count; PICKUP again on the now-empty cell does nothing."""
    s = make_state({(4, 4): TREE, (4, 5): TREE}, inv={WOOD: 5})
    s = step(s, PICKUP)
    assert_state(s, cells=cells_with({(4, 5): TREE}), agent=(4, 4), inv=inv_array({WOOD: 6}), steps=1)
    s = step(s, PICKUP)
    assert_state(s, cells=cells_with({(4, 5): TREE}), agent=(4, 4), inv=inv_array({WOOD: 6}), steps=2)
    s = step(step(s, RIGHT), PICKUP)
    assert_state(s, cells=cells_with({}), agent=(4, 5), inv=inv_array({WOOD: 7}), steps=4)


# (object, inventory that lacks one need): every need missing separately, plus a wrong tool.
PICKUP_UNMET = [
    pytest.param(PIG, {ARROW: 3}, id="pig-no-bow"),
    pytest.param(PIG, {BOW: 1}, id="pig-no-arrow"),
    pytest.param(PIG, {}, id="pig-nothing"),
    pytest.param(COW, {ARROW: 3}, id="cow-no-bow"),
    pytest.param(COW, {BOW: 1}, id="cow-no-arrow"),
    pytest.param(COW, {}, id="cow-nothing"),
    pytest.param(COAL_OBJ, {}, id="coal-no-pickaxe"),
    pytest.param(COAL_OBJ, {IRON_PICKAXE: 1}, id="coal-iron-pickaxe-is-not-stone-pickaxe"),
    pytest.param(IRON_OBJ, {}, id="iron-no-pickaxe"),
    pytest.param(IRON_OBJ, {IRON_PICKAXE: 1, BOW: 1}, id="iron-wrong-tools"),
    pytest.param(SILVER_OBJ, {STONE_PICKAXE: 1}, id="silver-stone-pickaxe-only"),
    pytest.param(GOLD, {STONE_PICKAXE: 1}, id="gold-stone-pickaxe-only"),
    pytest.param(DIAMOND_OBJ, {STONE_PICKAXE: 1, BOW: 1, ARROW: 1}, id="diamond-no-iron-pickaxe"),
]


@pytest.mark.parametrize("code,inv", PICKUP_UNMET)
def test_pickup_with_a_need_missing_does_nothing_but_count_a_step(code, inv):
    """A pickup whose tool or arrow is missing leaves map and inventory alone; steps still +1."""
    s0 = make_state({AGENT: code}, inv=inv, steps=5)
    s1 = step(s0, PICKUP)
    assert_state(s1, cells=cells_with({AGENT: code}), agent=AGENT, inv=inv_array(inv), steps=6)


@pytest.mark.parametrize("code", [LUMBERSHOP, WORKSPACE, FURNACE, FLOOR])
def test_pickup_on_station_or_floor_does_nothing(code):
    """Stations stay put and floor gives nothing, even with every item in stock."""
    full = {slot: 9 for slot in range(19)}
    objects = {AGENT: code} if code != FLOOR else {}
    s1 = step(make_state(objects, inv=full), PICKUP)
    assert_state(s1, cells=cells_with(objects), agent=AGENT, inv=inv_array(full), steps=1)


# --- Recipes ------------------------------------------------------------------------------------
# (station, action): (consumed, produced), from the SPEC table.
RECIPES = {
    (LUMBERSHOP, USE_1): ((WOOD,), STICK),
    (LUMBERSHOP, USE_2): ((WOOD, STONE), ARROW),
    (LUMBERSHOP, USE_3): ((WOOD, STRING), BOW),
    (WORKSPACE, USE_1): ((STONE, STICK), STONE_PICKAXE),
    (WORKSPACE, USE_2): ((IRON, STICK), IRON_PICKAXE),
    (FURNACE, USE_1): ((PORK, COAL), BAKED_PORK),
    (FURNACE, USE_2): ((BEEF, COAL), BAKED_BEEF),
    (FURNACE, USE_3): ((IRON_ORE, COAL), IRON),
    (FURNACE, USE_4): ((SILVER_ORE, COAL), SILVER),
}
RECIPE_IDS = [f"station{st}-use{a - 4}" for st, a in RECIPES]


@pytest.mark.parametrize("station,action", list(RECIPES), ids=RECIPE_IDS)
def test_recipe_with_ingredients_consumes_them_and_produces(station, action):
    """USE_k on its station: each ingredient -1, product +1, station stays, agent stays."""
    consumed, produced = RECIPES[station, action]
    s0 = make_state({AGENT: station}, inv={t: 3 for t in consumed} | {DIAMOND: 1})
    s1 = step(s0, action)
    assert_state(s1, cells=cells_with({AGENT: station}), agent=AGENT,
                 inv=inv_array({t: 2 for t in consumed} | {DIAMOND: 1, produced: 1}), steps=1)
    s2 = step(s1, action)  # repeatable while ingredients last
    assert_state(s2, cells=cells_with({AGENT: station}),
                 inv=inv_array({t: 1 for t in consumed} | {DIAMOND: 1, produced: 2}), steps=2)


def test_recipe_runs_until_ingredients_run_out():
    """Three wood make three sticks at the lumbershop; the fourth USE_1 does nothing."""
    s = make_state({AGENT: LUMBERSHOP}, inv={WOOD: 3})
    for _ in range(4):
        s = step(s, USE_1)
    assert_state(s, cells=cells_with({AGENT: LUMBERSHOP}), agent=AGENT, inv=inv_array({STICK: 3}), steps=4)


RECIPE_UNMET = [
    pytest.param(st, a, missing, id=f"station{st}-use{a - 4}-missing{missing}")
    for (st, a), (consumed, _) in RECIPES.items() for missing in consumed
]


@pytest.mark.parametrize("station,action,missing", RECIPE_UNMET)
def test_recipe_missing_one_ingredient_does_nothing(station, action, missing):
    """Each ingredient missing on its own: no item changes (the others are not consumed)."""
    consumed, _ = RECIPES[station, action]
    inv = {t: 4 for t in consumed if t != missing}
    s1 = step(make_state({AGENT: station}, inv=inv), action)
    assert_state(s1, cells=cells_with({AGENT: station}), agent=AGENT, inv=inv_array(inv), steps=1)


WRONG_STATION = [
    pytest.param(st, a, other, id=f"station{st}-use{a - 4}-at{other}")
    for (st, a) in RECIPES for other in (LUMBERSHOP, WORKSPACE, FURNACE) if other != st
]


@pytest.mark.parametrize("station,action,other", WRONG_STATION)
def test_recipe_at_the_wrong_station_does_nothing(station, action, other):
    """A recipe's exact ingredients, USE_k taken at another station: nothing happens."""
    consumed, _ = RECIPES[station, action]
    inv = {t: 1 for t in consumed}
    s1 = step(make_state({AGENT: other}, inv=inv), action)
    assert_state(s1, cells=cells_with({AGENT: other}), agent=AGENT, inv=inv_array(inv), steps=1)


@pytest.mark.parametrize("code,action", [
    (LUMBERSHOP, USE_4), (WORKSPACE, USE_3), (WORKSPACE, USE_4),
    (FLOOR, USE_1), (FLOOR, USE_4), (TREE, USE_1), (PIG, USE_2), (COAL_OBJ, USE_3), (DIAMOND_OBJ, USE_4),
])
def test_use_without_a_recipe_does_nothing(code, action):
    """USE_k where no recipe exists (unused slot, floor, pickable object), everything in stock."""
    full = {slot: 9 for slot in range(19)}
    objects = {AGENT: code} if code != FLOOR else {}
    s1 = step(make_state(objects, inv=full), action)
    assert_state(s1, cells=cells_with(objects), agent=AGENT, inv=inv_array(full), steps=1)


# --- Movement -----------------------------------------------------------------------------------

@pytest.mark.parametrize("action,target", [(UP, (3, 4)), (DOWN, (5, 4)), (LEFT, (4, 3)), (RIGHT, (4, 5))])
def test_moves_onto_floor(action, target):
    """UP = row - 1, DOWN = row + 1, LEFT = col - 1, RIGHT = col + 1."""
    s1 = step(make_state(inv={WOOD: 1}), action)
    assert_state(s1, cells=cells_with({}), agent=target, inv=inv_array({WOOD: 1}), steps=1)


@pytest.mark.parametrize("agent,action", [
    ((1, 1), UP), ((1, 1), LEFT), ((8, 8), DOWN), ((8, 8), RIGHT), ((1, 5), UP), ((6, 8), RIGHT),
    ((8, 1), LEFT), ((8, 1), DOWN),
])
def test_move_into_outer_wall_is_a_noop(agent, action):
    """Walking into the wall ring leaves the agent in place (the step still counts)."""
    s1 = step(make_state(agent=agent), action)
    assert_state(s1, cells=cells_with({}), agent=agent, inv=np.zeros(19), steps=1)


@pytest.mark.parametrize("obstacle", [BLOCK, WATER], ids=["rock", "water"])
@pytest.mark.parametrize("action,cell", [(UP, (3, 4)), (DOWN, (5, 4)), (LEFT, (4, 3)), (RIGHT, (4, 5))])
def test_move_into_interior_rock_or_water_is_a_noop(obstacle, action, cell):
    """An interior block (14) or water (15) cell stops the agent; the map is unchanged."""
    objects = {cell: obstacle}
    s1 = step(make_state(objects), action)
    assert_state(s1, cells=cells_with(objects), agent=AGENT, inv=np.zeros(19), steps=1)


def test_agent_boxed_in_cannot_move_at_all():
    """Rock above and left, water below and right: all four moves are no-ops."""
    objects = {(3, 4): BLOCK, (4, 3): BLOCK, (5, 4): WATER, (4, 5): WATER}
    s = make_state(objects)
    for a in (UP, DOWN, LEFT, RIGHT):
        s = step(s, a)
    assert_state(s, cells=cells_with(objects), agent=AGENT, steps=4)


@pytest.mark.parametrize("code", [TREE, PIG, COAL_OBJ, LUMBERSHOP, FURNACE, DIAMOND_OBJ])
def test_objects_do_not_block_and_moving_does_not_pick_up(code):
    """The agent walks onto an object cell and off again; the object stays, nothing is gained."""
    objects = {(4, 5): code}
    s = make_state(objects, inv={BOW: 1, ARROW: 1, STONE_PICKAXE: 1, IRON_PICKAXE: 1})
    s = step(s, RIGHT)
    assert_state(s, cells=cells_with(objects), agent=(4, 5),
                 inv=inv_array({BOW: 1, ARROW: 1, STONE_PICKAXE: 1, IRON_PICKAXE: 1}), steps=1)
    s = step(s, RIGHT)
    assert_state(s, cells=cells_with(objects), agent=(4, 6), steps=2)


# --- Saturation ---------------------------------------------------------------------------------

def test_pickup_saturates_at_255_and_still_removes_the_object():
    """Wood at 255 stays 255 after a tree pickup; the tree is gone."""
    s1 = step(make_state({AGENT: TREE}, inv={WOOD: 255}), PICKUP)
    assert_state(s1, cells=cells_with({}), inv=inv_array({WOOD: 255}), steps=1)


def test_hunting_saturated_pork_still_spends_the_arrow():
    """Pork 255, bow 255, arrow 255: pork stays 255, bow stays 255, arrow drops to 254."""
    s1 = step(make_state({AGENT: PIG}, inv={PORK: 255, BOW: 255, ARROW: 255}), PICKUP)
    assert_state(s1, cells=cells_with({}), inv=inv_array({PORK: 255, BOW: 255, ARROW: 254}), steps=1)


def test_recipe_product_saturates_at_255():
    """Stick at 255: USE_1 at the lumbershop spends the wood and leaves stick at 255."""
    s1 = step(make_state({AGENT: LUMBERSHOP}, inv={WOOD: 255, STICK: 255}), USE_1)
    assert_state(s1, cells=cells_with({AGENT: LUMBERSHOP}), inv=inv_array({WOOD: 254, STICK: 255}), steps=1)
    s2 = step(make_state({AGENT: FURNACE}, inv={SILVER_ORE: 1, COAL: 255, SILVER: 254}), USE_4)
    assert_state(s2, inv=inv_array({SILVER_ORE: 0, COAL: 254, SILVER: 255}), steps=1)
    s3 = step(s2.replace(inventory=s2.inventory.at[SILVER_ORE].set(1)), USE_4)
    assert_state(s3, inv=inv_array({SILVER_ORE: 0, COAL: 253, SILVER: 255}), steps=2)


# --- Out-of-range actions -----------------------------------------------------------------------
BAD_ACTIONS = [-1, 9, 100, -2, 10, 2**31 - 1, -(2**31)]


@pytest.mark.parametrize("action", BAD_ACTIONS)
def test_out_of_range_action_is_a_complete_noop_inside_jit(action):
    """Out-of-range actions return an identical state (steps too), where any valid action would act."""
    objects = {AGENT: PIG, (3, 4): TREE, (5, 4): WATER}
    inv = {BOW: 1, ARROW: 2, WOOD: 255}
    s0 = make_state(objects, inv=inv, steps=17)
    s1 = step(s0, jnp.int32(action))
    assert_state(s1, cells=cells_with(objects), agent=AGENT, inv=inv_array(inv), steps=17)
    assert int(s1.task) == 9


def test_out_of_range_actions_never_corrupt_later_steps():
    """Bad actions interleaved with a scripted sequence: the result is as if they were absent."""
    objects = {(4, 4): TREE, (4, 5): LUMBERSHOP}
    s = make_state(objects)
    for a in [-1, PICKUP, 9, 100, RIGHT, -1, USE_1, 9, 100, -5, LEFT, 12]:
        s = step(s, jnp.int32(a))
    assert_state(s, cells=cells_with({(4, 5): LUMBERSHOP}), agent=(4, 4), inv=inv_array({STICK: 1}), steps=4)


def test_out_of_range_actions_under_vmap_and_scan():
    """Batched scan: worlds given only bad actions stay identical; one valid world moves on."""
    s0 = make_state({AGENT: TREE}, steps=3)
    batch = jax.tree.map(lambda x: jnp.stack([x, x, x]), s0)
    acts = jnp.asarray([[-1, 9, 100, -1], [100, 9, -1, 9], [PICKUP, -1, DOWN, 9]], jnp.int32)

    @jax.jit
    def run(states, actions):
        def one(s, a_seq):
            return jax.lax.scan(lambda c, a: (world.step(c, a), None), s, a_seq)[0]
        return jax.vmap(one)(states, actions)

    out = run(batch, acts)
    for i in (0, 1):
        w = jax.tree.map(lambda x: x[i], out)
        assert_state(w, cells=cells_with({AGENT: TREE}), agent=AGENT, inv=np.zeros(19), steps=3)
    w = jax.tree.map(lambda x: x[2], out)
    assert_state(w, cells=cells_with({}), agent=(5, 4), inv=inv_array({WOOD: 1}), steps=5)


# --- A whole scripted episode -------------------------------------------------------------------

def test_scripted_bake_pork_episode():
    """Hand-planned 23-action solve of bake_pork on a hand-built map, checked step by step."""
    objects = {(1, 1): TREE, (1, 2): TREE, (1, 3): TREE, (1, 4): STONE_OBJ, (1, 5): STONE_OBJ,
               (1, 6): GRASS, (1, 7): LUMBERSHOP, (1, 8): WORKSPACE,
               (2, 8): COAL_OBJ, (2, 7): PIG, (2, 6): FURNACE, (5, 5): BLOCK, (6, 6): WATER}
    s = make_state(objects, agent=(1, 1))
    script = [  # (action, expected agent, expected nonzero inventory)
        (PICKUP, (1, 1), {WOOD: 1}), (RIGHT, (1, 2), {WOOD: 1}), (PICKUP, (1, 2), {WOOD: 2}),
        (RIGHT, (1, 3), {WOOD: 2}), (PICKUP, (1, 3), {WOOD: 3}), (RIGHT, (1, 4), {WOOD: 3}),
        (PICKUP, (1, 4), {WOOD: 3, STONE: 1}), (RIGHT, (1, 5), {WOOD: 3, STONE: 1}),
        (PICKUP, (1, 5), {WOOD: 3, STONE: 2}), (RIGHT, (1, 6), {WOOD: 3, STONE: 2}),
        (PICKUP, (1, 6), {WOOD: 3, STONE: 2, STRING: 1}), (RIGHT, (1, 7), {WOOD: 3, STONE: 2, STRING: 1}),
        (USE_1, (1, 7), {WOOD: 2, STONE: 2, STRING: 1, STICK: 1}),
        (USE_2, (1, 7), {WOOD: 1, STONE: 1, STRING: 1, STICK: 1, ARROW: 1}),
        (USE_3, (1, 7), {STONE: 1, STICK: 1, ARROW: 1, BOW: 1}),
        (RIGHT, (1, 8), {STONE: 1, STICK: 1, ARROW: 1, BOW: 1}),
        (USE_1, (1, 8), {ARROW: 1, BOW: 1, STONE_PICKAXE: 1}),
        (DOWN, (2, 8), {ARROW: 1, BOW: 1, STONE_PICKAXE: 1}),
        (PICKUP, (2, 8), {ARROW: 1, BOW: 1, STONE_PICKAXE: 1, COAL: 1}),
        (LEFT, (2, 7), {ARROW: 1, BOW: 1, STONE_PICKAXE: 1, COAL: 1}),
        (PICKUP, (2, 7), {BOW: 1, STONE_PICKAXE: 1, COAL: 1, PORK: 1}),
        (LEFT, (2, 6), {BOW: 1, STONE_PICKAXE: 1, COAL: 1, PORK: 1}),
        (USE_1, (2, 6), {BOW: 1, STONE_PICKAXE: 1, BAKED_PORK: 1}),
    ]
    for t, (a, agent, inv) in enumerate(script, start=1):
        s = step(s, a)
        assert_state(s, agent=agent, inv=inv_array(inv), steps=t)
    left = {(1, 7): LUMBERSHOP, (1, 8): WORKSPACE, (2, 6): FURNACE, (5, 5): BLOCK, (6, 6): WATER}
    assert_state(s, cells=cells_with(left), steps=23)
    assert bool(world.success(s))
