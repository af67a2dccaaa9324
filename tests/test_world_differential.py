"""Differential test: ``ceil_jax.world`` against the plain-Python model in ``reference_world``.

Hundreds of layouts from ``world.reset`` (train and shifted distributions, the three main tasks)
are driven by random action sequences that include out-of-range values.  The JAX side runs the
whole batch as one jitted ``vmap`` of ``lax.scan``; the reference steps each world in Python.  Every
step's cells, agent, inventory, step counter and observation must agree exactly.  Hypothesis adds
properties over random inventories, action sequences, layouts and arbitrary code maps.
"""
from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import reference_world as ref
from ceil_jax import world

MAIN_TASKS = {"bake_pork": 9, "bake_beef": 11, "smelt_silver": 16}
TRAIN_PER_TASK = 64  # 192 train layouts
SHIFTED_PER_TASK = 16  # 48 shifted layouts
N_STEPS = 400

OUT_OF_RANGE = np.array([-2, -1, 9, 10], np.int32)


def _action_sequences(rng: np.random.Generator, n: int, length: int) -> np.ndarray:
    """Random actions in -2..10, drawn as runs of 1-3 moves followed by 0-3 interactions
    (PICKUP twice as likely as each USE_k), with ~7% out-of-range values mixed in anywhere.
    The runs keep the agent acting on the cells it reaches, so pickups and recipes fire often."""
    out = np.empty((n, length), np.int32)
    interactions = np.array([4, 4, 5, 6, 7, 8], np.int32)
    for b in range(n):
        seq: list[int] = []
        while len(seq) < length:
            seq.extend(rng.integers(0, 4, size=rng.integers(1, 4)).tolist())
            seq.extend(rng.choice(interactions, size=rng.integers(0, 4)).tolist())
        out[b] = seq[:length]
    bad = rng.random((n, length)) < 0.07
    out[bad] = rng.choice(OUT_OF_RANGE, size=int(bad.sum()))
    return out


def _rollout(states: world.WorldState, actions):
    """Per-step (cells, agent, inventory, steps, obs grid, obs inventory) of every world."""

    def one(s, acts):
        def body(c, a):
            n = world.step(c, a)
            o = world.observe(n)
            return n, (n.cells, n.agent, n.inventory, n.steps, o.grid, o.inventory)

        return jax.lax.scan(body, s, acts)[1]

    return jax.vmap(one)(states, actions)


rollout = jax.jit(_rollout)
observe_batch = jax.jit(jax.vmap(world.observe))
reset = jax.jit(world.reset)
# Layouts with per-world key, task and distribution (LayoutParams is a pytree, so it vmaps too).
reset_batch = jax.jit(jax.vmap(world.reset))


def _layouts(specs) -> world.WorldState:
    """One reset per (seed, task, params) triple, all in a single jitted vmap."""
    keys = jnp.stack([jax.random.PRNGKey(seed) for seed, _, _ in specs])
    tasks = jnp.asarray([task for _, task, _ in specs], jnp.int32)
    params = jax.tree.map(lambda *xs: jnp.stack(xs), *[p for _, _, p in specs])
    return reset_batch(keys, tasks, params)


def _start_inventories(rng: np.random.Generator, n: int) -> np.ndarray:
    """Mixed starting inventories: a third empty, a half random small counts with tools, the rest
    near saturation, so that recipes fire and counts hit 255."""
    inv = np.zeros((n, 19), np.uint8)
    kind = rng.choice(3, size=n, p=[1 / 3, 1 / 2, 1 / 6])
    small = rng.integers(0, 4, size=(n, 19)) * (rng.random((n, 19)) < 0.6)
    high = rng.integers(250, 256, size=(n, 19)) * (rng.random((n, 19)) < 0.5)
    inv[kind == 1] = small[kind == 1]
    inv[kind == 2] = np.maximum(high, small)[kind == 2]
    return inv


def _agents_on_stations(rng: np.random.Generator, states: world.WorldState, every: int) -> np.ndarray:
    """Agent positions with every ``every``-th world's agent moved onto one of its stations
    (objects do not block, so that is a legal state) so that its first USE_k actions count."""
    agent = np.array(states.agent)
    cells = np.asarray(states.cells)
    for b in range(0, len(agent), every):
        rows, cols = np.nonzero((cells[b] >= 11) & (cells[b] <= 13))
        k = rng.integers(len(rows))
        agent[b] = rows[k], cols[k]
    return agent


def _reference_from(state_b) -> ref.RefWorld:
    """A RefWorld holding the same (host) state as one JAX world."""
    cells, agent, inventory, steps = state_b
    return ref.RefWorld(cells.tolist(), agent.tolist(), inventory.tolist(), int(steps))


class EventLog:
    """What the reference did, to prove the random walks exercise every rule."""

    def __init__(self):
        self.pickups = collections.Counter()  # object code -> successful pickups
        self.recipes = collections.Counter()  # (station code, k) -> successful crafts
        self.failed = collections.Counter()  # "pickup"/"use" attempts on an object that did nothing
        self.blocked = 0
        self.bad_actions = 0
        self.saturated = 0

    def record(self, before: ref.RefWorld, after: ref.RefWorld, action: int):
        r, c = before.agent
        code = before.cells[r][c]
        if not 0 <= action < 9:
            self.bad_actions += 1
        elif action < 4:
            self.blocked += before.agent == after.agent
        elif before.inventory != after.inventory or before.cells != after.cells:
            name = ref.OBJECT_NAMES[code - 1]
            if action == 4:
                self.pickups[code] += 1
                product = ref.PICKUP_RULES[name][0]
            else:
                self.recipes[code, action - 4] += 1
                product = ref.RECIPE_RULES[name, action - 4][1]
            self.saturated += before.inventory[ref.ITEM[product]] == 255
        elif 1 <= code <= 13:
            self.failed["pickup" if action == 4 else "use"] += 1


def _compare(start, actions: np.ndarray, traj, log: EventLog | None = None):
    """Step references from ``start`` (host arrays, batched) through ``actions`` [B, T] and assert
    that every step equals ``traj`` (host arrays from ``rollout``)."""
    cells_t, agent_t, inv_t, steps_t, grid_t, obs_inv_t = traj
    cells_l, agent_l, inv_l, steps_l = (cells_t.tolist(), agent_t.tolist(), inv_t.tolist(),
                                        steps_t.tolist())
    obs_inv_l = obs_inv_t.tolist()
    for b in range(actions.shape[0]):
        w = _reference_from(tuple(x[b] for x in start))
        for t, a in enumerate(actions[b].tolist()):
            before = w.copy() if log is not None else None
            w.step(a)
            if log is not None:
                log.record(before, w, a)
            where = f"world {b} step {t} action {a}"
            assert w.cells == cells_l[b][t], f"cells differ at {where}"
            assert w.agent == agent_l[b][t], f"agent differs at {where}: ref {w.agent} jax {agent_l[b][t]}"
            assert w.inventory == inv_l[b][t], f"inventory differs at {where}: ref {w.inventory} jax {inv_l[b][t]}"
            assert w.steps == steps_l[b][t], f"steps differ at {where}: ref {w.steps} jax {steps_l[b][t]}"
            assert w.inventory == obs_inv_l[b][t], f"observed inventory differs at {where}"
            assert ref.observe_bytes(w.cells, w.agent) == grid_t[b, t].tobytes(), f"observation differs at {where}"


def _host(states: world.WorldState):
    return tuple(np.asarray(x) for x in (states.cells, states.agent, states.inventory, states.steps))


def test_many_layouts_random_actions_agree_with_reference_every_step():
    """240 reset layouts x 400 random actions: states and observations match at every step."""
    train, shifted = world.LayoutParams.train(), world.LayoutParams.shifted()
    specs = [(1000 * i + j, task, train) for i, task in enumerate(MAIN_TASKS.values())
             for j in range(TRAIN_PER_TASK)]
    specs += [(1000 * i + 500 + j, task, shifted) for i, task in enumerate(MAIN_TASKS.values())
              for j in range(SHIFTED_PER_TASK)]
    states = _layouts(specs)
    n = states.cells.shape[0]
    assert n == 240
    # Sanity of the inputs: wall ring, agent on bare floor, and the shifted layouts really are
    # more obstructed (4-6 rocks + 3-5 water against 1-3 + 1-3).
    cells, agent = np.asarray(states.cells), np.asarray(states.agent)
    ring = np.ones((10, 10), bool)
    ring[1:-1, 1:-1] = False
    assert (cells[:, ring] == 14).all()
    assert (cells[np.arange(n), agent[:, 0], agent[:, 1]] == 0).all()
    obstacles = (cells[:, 1:-1, 1:-1] >= 14).sum(axis=(1, 2))
    assert obstacles[:192].max() <= 6 and obstacles[192:].min() >= 7

    rng = np.random.default_rng(20240613)
    states = states.replace(inventory=jnp.asarray(_start_inventories(rng, n)),
                            agent=jnp.asarray(_agents_on_stations(rng, states, every=4)))
    actions = _action_sequences(rng, n, N_STEPS)

    start = _host(states)
    # Initial observations (before any action) agree too.
    obs0 = observe_batch(states)
    grid0 = np.asarray(obs0.grid)
    for b in range(n):
        w = _reference_from(tuple(x[b] for x in start))
        assert ref.observe_bytes(w.cells, w.agent) == grid0[b].tobytes(), f"initial observation of world {b}"
    np.testing.assert_array_equal(np.asarray(obs0.inventory), start[2])

    traj = tuple(np.asarray(x) for x in rollout(states, jnp.asarray(actions)))
    log = EventLog()
    _compare(start, actions, traj, log)

    # The walks must have exercised every rule, or the agreement above proves little.
    assert set(log.pickups) == set(range(1, 11)), f"pickups seen: {dict(log.pickups)}"
    want_recipes = {(11, 1), (11, 2), (11, 3), (12, 1), (12, 2), (13, 1), (13, 2), (13, 3), (13, 4)}
    assert set(log.recipes) == want_recipes, f"recipes seen: {dict(log.recipes)}"
    assert min(log.pickups.values()) >= 5 and min(log.recipes.values()) >= 5
    assert sum(log.pickups.values()) > 800 and sum(log.recipes.values()) > 150
    assert log.failed["pickup"] > 500 and log.failed["use"] > 500
    assert log.blocked > 2000 and log.bad_actions > 2000 and log.saturated >= 5
    # Inventories really grow from empty starts.
    empty = start[2].sum(axis=1) == 0
    gained = traj[2][empty, -1].astype(int).sum(axis=1)
    assert (gained >= 1).mean() > 0.9 and gained.mean() > 3, gained


# --- Hypothesis properties ----------------------------------------------------------------------
H_STEPS = 64
inventory_counts = st.lists(st.one_of(st.integers(0, 3), st.integers(0, 3), st.integers(250, 255)),
                            min_size=19, max_size=19)
action_lists = st.lists(st.one_of(st.integers(0, 8), st.sampled_from([4, 4, 5, 6, 7, 8]),
                                  st.integers(-3, 12)), min_size=1, max_size=H_STEPS)


def _pad(actions):
    """Pad to the fixed scan length with an out-of-range (no-op) action, so nothing recompiles."""
    return np.asarray(actions + [9] * (H_STEPS - len(actions)), np.int32)[None]


def _check_single(state: world.WorldState, actions):
    batch = jax.tree.map(lambda x: x[None], state)
    acts = _pad(actions)
    traj = tuple(np.asarray(x) for x in rollout(batch, jnp.asarray(acts)))
    _compare(_host(batch), acts, traj)
    grid0 = np.asarray(world.observe(state).grid)
    assert ref.observe(np.asarray(state.cells).tolist(), np.asarray(state.agent).tolist()) == grid0.tolist()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), task=st.integers(0, 18), shifted=st.booleans(),
       inventory=inventory_counts, actions=action_lists)
def test_property_reset_layout_random_inventory_and_actions_agree(seed, task, shifted, inventory, actions):
    """Any task's layout (train or shifted), any small or near-full inventory, any actions."""
    params = world.LayoutParams.shifted() if shifted else world.LayoutParams.train()
    s = reset(jax.random.PRNGKey(seed), task, params)
    s = s.replace(inventory=jnp.asarray(inventory, jnp.uint8))
    _check_single(s, actions)


interior_codes = st.lists(st.one_of(st.just(0), st.integers(0, 15)), min_size=64, max_size=64)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(codes=interior_codes, row=st.integers(1, 8), col=st.integers(1, 8), inventory=inventory_counts,
       actions=action_lists, steps=st.integers(0, 10_000))
def test_property_arbitrary_code_maps_agree(codes, row, col, inventory, actions, steps):
    """Arbitrary interiors (any mix of codes 0..15, several stations of a kind), agent on a
    passable cell, random inventory and step counter: the two models still agree."""
    cells = np.full((10, 10), 14, np.uint8)
    cells[1:-1, 1:-1] = np.asarray(codes, np.uint8).reshape(8, 8)
    if cells[row, col] >= 14:
        cells[row, col] = 0
    s = world.WorldState(cells=jnp.asarray(cells), agent=jnp.asarray([row, col], jnp.int32),
                         inventory=jnp.asarray(inventory, jnp.uint8), task=jnp.int32(9),
                         steps=jnp.int32(steps))
    _check_single(s, actions)
