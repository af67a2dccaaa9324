"""The Mining grid world as pure, jittable functions over fixed-size arrays (SPEC 1).

State is a ``WorldState`` pytree; the layout distribution is a ``LayoutParams`` pytree, so both
vmap.  Cells are one uint8 code map [10, 10] (see ``rules``): 0 floor, 1..13 objects, 14 block
(wall or rock), 15 water.  Observation planes are rebuilt from it by ``observe``.
"""
from __future__ import annotations

import functools
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from . import bits
from . import rules as R
from . import tasks as T
from . import trees

# Device copies of the rule tables.
_REQUIRE = jnp.asarray(R.INTERACT_REQUIRE)
_DELTA = jnp.asarray(R.INTERACT_DELTA)
_REMOVE = jnp.asarray(R.INTERACT_REMOVE)
_VALID = jnp.asarray(R.INTERACT_VALID)
_MOVES = jnp.asarray(R.MOVES)
_REQUIRED = jnp.asarray(T.REQUIRED)
_PRODUCT = jnp.asarray(T.PRODUCT)

# Interior cells (row-major over the 8 x 8 interior) and the fallback obstacle pattern.
_INTERIOR_RC = np.stack(np.divmod(np.arange(R.N_INTERIOR), R.INTERIOR), -1) + 1  # [64, 2]
# Cells with both interior coordinates odd: obstacles there never disconnect the floor
# (every floor cell has an even coordinate, and even rows/columns stay fully open).
_SAFE = jnp.asarray(((_INTERIOR_RC[:, 0] - 1) % 2 == 1) & ((_INTERIOR_RC[:, 1] - 1) % 2 == 1))
N_SAFE = int(np.asarray(_SAFE).sum())  # 16
_IR, _IC = jnp.asarray(_INTERIOR_RC[:, 0]), jnp.asarray(_INTERIOR_RC[:, 1])


@struct.dataclass
class LayoutParams:
    """A layout distribution (SPEC 1).  All leaves are int32 arrays, so it can be vmapped.

    rocks, water: [2] (min, max) counts of each obstacle type in the interior.
    extra_min, extra_max: [14] (indexed by cell code) distractor counts per object type, on top of
    what the main task needs; stations have min = max = 1.
    """

    rocks: jax.Array
    water: jax.Array
    extra_min: jax.Array
    extra_max: jax.Array
    tries: int = struct.field(pytree_node=False, default=16)  # rejection draws before the fallback

    @classmethod
    def make(cls, rocks=(1, 3), water=(1, 3), extras: Mapping[str, tuple[int, int]] | None = None,
             tries: int = 16) -> "LayoutParams":
        """Validated constructor.  ``extras`` maps pickable object names to (min, max)."""
        extras = dict(extras if extras is not None else {k: (0, v) for k, v in R.DISTRACTOR_MAX.items()})
        unknown = set(extras) - set(R.OBJECTS[:10])
        if unknown:
            raise ValueError(f"unknown distractor objects {sorted(unknown)}; allowed: {', '.join(R.OBJECTS[:10])}")
        lo = np.zeros(R.N_OBJECTS + 1, np.int32)
        hi = np.zeros(R.N_OBJECTS + 1, np.int32)
        for name, (a, b) in extras.items():
            lo[R.OBJECT_ID[name]], hi[R.OBJECT_ID[name]] = a, b
        for s in R.STATIONS:
            lo[s] = hi[s] = 1
        for label, (a, b) in (("rocks", rocks), ("water", water)):
            if not 0 <= a <= b:
                raise ValueError(f"{label} range {(a, b)} must satisfy 0 <= min <= max")
        bad = [R.OBJECTS[c - 1] for c in range(1, R.N_OBJECTS + 1) if not 0 <= lo[c] <= hi[c]]
        if bad:
            raise ValueError(f"distractor ranges of {bad} must satisfy 0 <= min <= max")
        if tries < 1:
            raise ValueError(f"tries must be >= 1, got {tries}")
        obstacles = rocks[1] + water[1]
        if obstacles > N_SAFE:
            raise ValueError(
                f"at most {N_SAFE} obstacles (rocks max + water max) are allowed so that the floor "
                f"can always stay connected; got {obstacles}")
        worst = obstacles + int(T.REQUIRED.sum(1).max()) + int(hi.sum()) + 1
        if worst > R.N_INTERIOR:
            raise ValueError(
                f"layout cannot fit in the {R.N_INTERIOR} interior cells: up to {obstacles} obstacles "
                f"+ {int(T.REQUIRED.sum(1).max())} task objects + {int(hi.sum())} extras and stations "
                f"+ the agent = {worst}")
        return cls(jnp.asarray(rocks, jnp.int32), jnp.asarray(water, jnp.int32),
                   jnp.asarray(lo), jnp.asarray(hi), tries)

    @classmethod
    def train(cls) -> "LayoutParams":
        """The training distribution: 1-3 rocks, 1-3 water, SPEC distractors."""
        return cls.make()

    @classmethod
    def eval(cls) -> "LayoutParams":
        """Same distribution as ``train``; unseen because its keys come from ``stream(.., 'eval')``."""
        return cls.make()

    @classmethod
    def shifted(cls) -> "LayoutParams":
        """Environment adaptation: 4-6 rocks, 3-5 water, doubled distractor maxima."""
        return cls.make(rocks=(4, 6), water=(3, 5),
                        extras={k: (0, 2 * v) for k, v in R.DISTRACTOR_MAX.items()})


DISTRIBUTIONS = ("train", "eval", "shifted")
STREAMS = {"train": 0, "eval": 1}


def layout_params(name: str) -> LayoutParams:
    """The named distribution; ValueError names the allowed ones."""
    if name not in DISTRIBUTIONS:
        raise ValueError(f"unknown layout distribution {name!r}; allowed: {', '.join(DISTRIBUTIONS)}")
    return getattr(LayoutParams, name)()


def stream(key, name: str):
    """The key of a disjoint stream (``'train'`` or ``'eval'``) derived from ``key``."""
    if name not in STREAMS:
        raise ValueError(f"unknown key stream {name!r}; allowed: {', '.join(STREAMS)}")
    return jax.random.fold_in(key, STREAMS[name])


@struct.dataclass
class WorldState:
    """One world.  cells uint8 [10, 10]; agent int32 [2] (row, col); inventory uint8 [19];
    task int32 (the main task id); steps int32 (primitive actions taken this episode)."""

    cells: jax.Array
    agent: jax.Array
    inventory: jax.Array
    task: jax.Array
    steps: jax.Array


@struct.dataclass
class Observation:
    """grid uint8 [10, 10, 16] planes (agent, block, water, objects 1..13); inventory uint8 [19]."""

    grid: jax.Array
    inventory: jax.Array


def _connected(free):
    """Whether the floor cells (bool [10, 10]) form one 4-connected region."""
    free_bits = bits.pack(free)
    flat = free.reshape(-1)
    seed_idx = jnp.argmax(flat)
    seed = bits.pack(jnp.zeros(R.SIZE * R.SIZE, bool).at[seed_idx].set(True).reshape(R.SIZE, R.SIZE))

    def body(carry):
        reach, _ = carry
        nxt = bits.spread(reach, free_bits)
        return nxt, jnp.any(nxt != reach)

    reach, _ = jax.lax.while_loop(lambda c: c[1], body, (seed, jnp.array(True)))
    return jnp.all(reach == free_bits)


def _obstacles(key, params: LayoutParams):
    """Rock and water masks over the 64 interior cells, floor connected (reject and redraw).

    Up to ``params.tries - 1`` unconstrained draws; the last draw places obstacles only on the
    16 safe cells, which keeps the floor connected by construction.
    """

    def draw(k, safe):
        k1, k2, k3 = jax.random.split(k, 3)
        n_rock = jax.random.randint(k1, (), params.rocks[0], params.rocks[1] + 1)
        n_water = jax.random.randint(k2, (), params.water[0], params.water[1] + 1)
        u = jax.random.uniform(k3, (R.N_INTERIOR,)) + jnp.where(safe & ~_SAFE, 2.0, 0.0)
        rank = jnp.zeros(R.N_INTERIOR, jnp.int32).at[jnp.argsort(u)].set(jnp.arange(R.N_INTERIOR))
        rock = rank < n_rock
        water = (rank >= n_rock) & (rank < n_rock + n_water)
        free = jnp.zeros((R.SIZE, R.SIZE), bool).at[_IR, _IC].set(~(rock | water))
        return rock, water, _connected(free)

    def cond(c):
        return ~c[-1]

    def body(c):
        key, tries, _, _, _ = c
        key, sub = jax.random.split(key)
        rock, water, ok = draw(sub, tries >= params.tries - 1)
        return key, tries + 1, rock, water, ok

    none = jnp.zeros(R.N_INTERIOR, bool)
    _, _, rock, water, _ = jax.lax.while_loop(cond, body, (key, jnp.int32(0), none, none, jnp.array(False)))
    return rock, water


def object_counts(key, task, params: LayoutParams):
    """Objects to place, int32 [14] by cell code: the task's needs plus sampled extras."""
    extra = jax.random.randint(key, (R.N_OBJECTS + 1,), params.extra_min, params.extra_max + 1)
    return _REQUIRED[task] + extra


def reset(key, task, params: LayoutParams) -> WorldState:
    """A fresh layout for main task ``task`` (int, traceable) drawn from ``params``."""
    k_obst, k_count, k_place = jax.random.split(key, 3)
    rock, water = _obstacles(k_obst, params)
    counts = object_counts(k_count, task, params)
    total = counts.sum()
    # Floor cells in random order (obstacles sort last); slot j of that order gets object code j.
    u = jax.random.uniform(k_place, (R.N_INTERIOR,)) + jnp.where(rock | water, 2.0, 0.0)
    order = jnp.argsort(u)
    cum = jnp.cumsum(counts[1:])  # [13]
    slot = jnp.arange(R.N_INTERIOR)
    slot_code = jnp.where(slot < total, 1 + jnp.sum(slot[:, None] >= cum[None, :], axis=1), 0)
    code = jnp.zeros(R.N_INTERIOR, jnp.int32).at[order].set(slot_code)
    code = jnp.where(rock, R.BLOCK, jnp.where(water, R.WATER, code))
    cells = jnp.full((R.SIZE, R.SIZE), R.BLOCK, jnp.uint8).at[_IR, _IC].set(code.astype(jnp.uint8))
    agent_cell = order[total]
    agent = jnp.stack([_IR[agent_cell], _IC[agent_cell]]).astype(jnp.int32)
    return WorldState(cells=cells, agent=agent, inventory=jnp.zeros(R.N_ITEMS, jnp.uint8),
                      task=jnp.asarray(task, jnp.int32), steps=jnp.int32(0))


def step(state: WorldState, action) -> WorldState:
    """Apply one primitive action (int32 0..8).  Any other value is a no-op: the state, its step
    counter included, is returned unchanged.  Moves into block or water do nothing; an interaction
    whose needs are unmet does nothing (both still count as a step)."""
    a = jnp.asarray(action, jnp.int32)
    in_range = (a >= 0) & (a < R.N_ACTIONS)
    is_move = (a >= 0) & (a < R.PICKUP)
    target = state.agent + _MOVES[jnp.clip(a, 0, 3)]
    passable = state.cells[target[0], target[1]] < R.BLOCK
    agent = jnp.where(is_move & passable, target, state.agent)

    slot = jnp.clip(a - R.PICKUP, 0, R.N_INTERACTIONS - 1)
    code = state.cells[state.agent[0], state.agent[1]].astype(jnp.int32)
    inv = state.inventory.astype(jnp.int32)
    ok = (in_range & ~is_move & _VALID[code, slot] & jnp.all(inv >= _REQUIRE[code, slot]))
    inventory = jnp.where(ok, jnp.clip(inv + _DELTA[code, slot], 0, 255), inv).astype(jnp.uint8)
    removed = state.cells.at[state.agent[0], state.agent[1]].set(R.EMPTY)
    cells = jnp.where(ok & _REMOVE[code, slot], removed, state.cells)
    return state.replace(cells=cells, agent=agent, inventory=inventory,
                         steps=state.steps + in_range.astype(jnp.int32))


# Plane p of the observation holds cells whose code is _PLANE_CODE[p] (plane 0 is the agent).
_PLANE_CODE = jnp.asarray([-1, R.BLOCK, R.WATER] + list(range(1, R.N_OBJECTS + 1)), jnp.int32)
N_PLANES = 16


def planes(cells, agent):
    """Observation planes uint8 [10, 10, 16] from a code map [10, 10] and agent [2]."""
    grid = cells.astype(jnp.int32)[..., None] == _PLANE_CODE
    grid = grid.at[agent[0], agent[1], 0].set(True)
    return grid.astype(jnp.uint8)


def observe(state: WorldState) -> Observation:
    """The learner's observation of ``state``."""
    return Observation(grid=planes(state.cells, state.agent), inventory=state.inventory)


def success(state: WorldState):
    """Whether the main task is done (its product count >= 1)."""
    return state.inventory[_PRODUCT[state.task]] >= 1


# --- Layout banks: cheap auto-reset (SPEC 8: a full reset every step costs more than the step) --

def make_bank(key, task, params: LayoutParams, size: int) -> WorldState:
    """``size`` fresh layouts stacked on a leading axis (a batched WorldState)."""
    keys = jax.random.split(key, size)
    return jax.vmap(reset, in_axes=(0, None, None))(keys, task, params)


# The layout programs below run once per protocol, trainer or evaluation (the bank refreshed
# every chunk is part of the trainer's act): XLA's default optimisation took ~15 s to compile
# one and level 0 ~3 s (2-core machine, 4 lanes x 128 layouts), and the layouts are the same bit
# for bit (integer and comparison arithmetic on random bits; compared on the train and shifted
# distributions), so they are compiled at level 0 whatever XLA_FLAGS asks.
_QUICK_COMPILE = {"xla_backend_optimization_level": 0}


@functools.partial(jax.jit, static_argnums=(3,), compiler_options=_QUICK_COMPILE)
def make_banks(keys, task, params: LayoutParams, size: int) -> WorldState:
    """``make_bank`` for each key of ``keys`` [L]: WorldState [L, size].  One compiled program per
    (size, L), shared by every protocol and trainer (the task and the layout parameters are
    traced), so building a protocol or a trainer does not compile the layout generator again."""
    return jax.vmap(lambda k: make_bank(k, task, params, size))(keys)


@functools.partial(jax.jit, compiler_options=_QUICK_COMPILE)
def resets(keys, task, params: LayoutParams) -> WorldState:
    """``reset`` of each key of ``keys`` [n]: WorldState [n] (one compiled program per n, shared
    like ``make_banks``)."""
    return jax.vmap(reset, in_axes=(0, None, None))(keys, task, params)


def take(bank: WorldState, index) -> WorldState:
    """Layout ``index`` of a bank (index int, traceable)."""
    return jax.tree.map(lambda x: x[index], bank)


def reset_done(states: WorldState, done, bank: WorldState, cursor):
    """Replace the finished worlds of a batch with fresh layouts from ``bank``.

    states: batched WorldState [B]; done: bool [B]; bank: batched WorldState [M]; cursor: int32,
    the next unused bank entry.  Finished worlds take consecutive entries, so no two share a
    layout until the bank wraps.  Returns (states, cursor)."""
    size = bank.steps.shape[0]
    slot = cursor + jnp.cumsum(done.astype(jnp.int32)) - 1
    fresh = take(bank, slot % size)
    states = trees.where(done, fresh, states)
    return states, cursor + jnp.sum(done.astype(jnp.int32))
