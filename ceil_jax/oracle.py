"""The teacher's knowledge (SPEC 3): distance fields, the expert primitive, the valid chain of an
intention instance, the T* table and the expert rollout.  All jittable and vmappable.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import bits
from . import rules as R
from . import tasks as T
from . import world as W

MAX_DIST = R.N_INTERIOR - 1  # a shortest path over at most 64 floor cells has <= 63 moves
UNREACHABLE = MAX_DIST + 1  # distance reported where no target is reachable

_PRODUCT = jnp.asarray(T.PRODUCT)
_CHILDREN = jnp.asarray(T.CHILDREN)
_OWN_OBJECT = jnp.asarray(T.OWN_OBJECT)
_OWN_ACTION = jnp.asarray(T.OWN_ACTION)
_IS_TOOL = jnp.asarray(R.IS_TOOL)
_MOVES = jnp.asarray(R.MOVES)


def _passable_bits(cells):
    return bits.pack(cells < R.BLOCK)


def distance_field(cells, target_code):
    """BFS distance int32 [10, 10] from every cell to the nearest cell holding ``target_code``,
    through passable cells, by MAX_DIST fixed relaxation steps; UNREACHABLE elsewhere (and on
    impassable cells)."""
    passable = _passable_bits(cells)
    reach0 = bits.pack(cells == target_code) & passable

    def body(_, c):
        reach, dist = c
        return bits.spread(reach, passable), dist + (~bits.unpack(reach)).astype(jnp.int32)

    _, dist = jax.lax.fori_loop(0, UNREACHABLE, body, (reach0, jnp.zeros((R.SIZE, R.SIZE), jnp.int32)))
    return dist


def nearest_move(cells, agent, target_code):
    """The move (0..3) to the agent's neighbour nearest to a ``target_code`` cell; ties go to the
    first of UP, DOWN, LEFT, RIGHT; 0 (UP) when no target is reachable (``nearest_moves``)."""
    return jnp.argmax(nearest_moves(cells, agent, target_code)).astype(jnp.int32)


def nearest_moves(cells, agent, target_code):
    """bool [4] (UP, DOWN, LEFT, RIGHT): the moves to the agent's neighbours nearest to a
    ``target_code`` cell, every move on a shortest path; all False when no target is reachable.

    Same relaxation as ``distance_field`` grown from the targets, stopped as soon as it reaches
    one of the four neighbours (the first neighbours reached are exactly the nearest), when it
    stops growing, or after MAX_DIST steps.  Under vmap the loop runs until the slowest lane is
    done, typically ~15 steps instead of 64."""
    passable = _passable_bits(cells)
    reach0 = bits.pack(cells == target_code) & passable
    nb = agent[None, :] + _MOVES  # [4, 2]; the agent is inside the wall ring, so these are on-grid
    rows, cols = nb[:, 0], nb[:, 1].astype(jnp.uint32)

    def hits(reach):
        return ((reach[rows] >> cols) & 1) != 0

    def cond(c):
        reach, k, growing = c
        return (k < MAX_DIST) & growing & ~jnp.any(hits(reach))

    def body(c):
        reach, k, _ = c
        nxt = bits.spread(reach, passable)
        return nxt, k + 1, jnp.any(nxt != reach)

    reach, _, _ = jax.lax.while_loop(cond, body, (reach0, jnp.int32(0), jnp.array(True)))
    return hits(reach)


def expert_primitive(cells, agent, task):
    """The expert's primitive for ``task``'s own step: the own action when the agent stands on the
    target object, else the move to the neighbour nearest to one (ties: UP, DOWN, LEFT, RIGHT).
    With no reachable target every distance ties and the answer is UP."""
    code = _OWN_OBJECT[task]
    on_target = cells[agent[0], agent[1]] == code
    move = nearest_move(cells, agent, code)
    return jnp.where(on_target, _OWN_ACTION[task], move)


def chain_of(inventory, task):
    """The valid chain's task ids int32 [8] (-1 padded), its length, and the deepest task (whose
    own step gives the expert primitive), from ``inventory`` uint8 [19] alone."""
    copy = inventory.astype(jnp.int32)
    chain = jnp.full(T.MAX_DEPTH, -1, jnp.int32)
    cur, length, walking = jnp.asarray(task, jnp.int32), jnp.int32(0), jnp.array(True)
    for d in range(T.MAX_DEPTH):
        unmet = jnp.int32(-1)
        for k in range(T.MAX_CHILDREN):
            c = _CHILDREN[cur, k]
            look = walking & (c >= 0) & (unmet < 0)
            p = _PRODUCT[jnp.maximum(c, 0)]
            met = copy[p] >= 1
            take = look & met & ~_IS_TOOL[p]
            copy = copy.at[p].add(-take.astype(jnp.int32))
            unmet = jnp.where(look & ~met, c, unmet)
        found = walking & (unmet >= 0)
        chain = chain.at[d].set(jnp.where(found, unmet, -1))
        cur = jnp.where(found, unmet, cur)
        length = length + found.astype(jnp.int32)
        walking = found
    return chain, length, cur


def shortest_moves(cells, agent, task):
    """(bool [9] over the primitives, int32 a*): the expert's primitive a* for ``task``'s own step
    (``expert_primitive``) and the primitives on a shortest path to it: on the target the own
    action alone, off it every move to a nearest neighbour (a* is the first of them by UP, DOWN,
    LEFT, RIGHT; UP alone when no target is reachable)."""
    code = _OWN_OBJECT[task]
    on_target = cells[agent[0], agent[1]] == code
    near = nearest_moves(cells, agent, code)
    move = jnp.argmax(near).astype(jnp.int32)
    a_star = jnp.where(on_target, _OWN_ACTION[task], move)
    idx = jnp.arange(R.N_ACTIONS)
    moves = jnp.concatenate([near, jnp.zeros(R.N_ACTIONS - 4, bool)]) | (idx == move)
    return jnp.where(on_target, idx == a_star, moves), a_star


def valid_chain(state: W.WorldState, task, base_count):
    """Valid chain of the intention instance (``task``, product count ``base_count`` at push).

    Returns (chain int32 [8] padded with -1, length int32, expert_action int32 0..8,
    satisfied bool: the product count is above ``base_count``)."""
    task = jnp.asarray(task, jnp.int32)
    chain, length, deepest = chain_of(state.inventory, task)
    action = expert_primitive(state.cells, state.agent, deepest)
    satisfied = state.inventory[_PRODUCT[task]].astype(jnp.int32) > base_count
    return chain, length, action, satisfied


def expert_action(state: W.WorldState):
    """The top-down expert's primitive for the state's main task (instance pushed at count 0)."""
    return valid_chain(state, state.task, 0)[2]


def solve(key, task, params: W.LayoutParams, max_steps):
    """The expert rollout: reset a layout and take ``a*`` until the main task is done or
    ``max_steps`` primitives were taken.  Returns (success bool, steps int32)."""
    state = W.reset(key, task, params)

    def cond(s):
        return ~W.success(s) & (s.steps < max_steps)

    def body(s):
        return W.step(s, expert_action(s))

    state = jax.lax.while_loop(cond, body, state)
    return W.success(state), state.steps


def expert_trajectory(state: W.WorldState, length: int):
    """The expert's actions int32 [length] from ``state`` (-1 once the main task is done) and the
    states after each of them (a batched WorldState)."""

    def body(s, _):
        a = jnp.where(W.success(s), -1, expert_action(s))
        s = W.step(s, a)
        return s, (a, s)

    _, (actions, states) = jax.lax.scan(body, state, None, length=length)
    return actions, states


T_STAR_LAYOUTS = 1000
T_STAR_SEED = 20240101
T_STAR_MAX_STEPS = 1000


@functools.partial(jax.jit, static_argnums=(2,))
def _expert_lengths(key, params, n):
    keys = jax.random.split(key, n)
    per_task = jax.vmap(lambda t: jax.vmap(solve, in_axes=(0, None, None, None))(keys, t, params, T_STAR_MAX_STEPS))
    ok, steps = per_task(jnp.arange(T.N_TASKS))
    return ok, steps


def _params_key(params: W.LayoutParams):
    return tuple(tuple(np.asarray(x).tolist()) for x in (params.rocks, params.water, params.extra_min, params.extra_max)) + (params.tries,)


_CACHE: dict = {}
CACHE_ENV = "CEIL_JAX_CACHE_DIR"  # where the T* table is cached on disk (unset: ~/.cache/ceil_jax)


def _disk_path(k) -> str:
    import hashlib
    import os

    from . import __version__
    root = os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "ceil_jax")
    digest = hashlib.sha256(repr((k, __version__, jax.__version__)).encode()).hexdigest()[:20]
    return os.path.join(root, f"expert_lengths_{digest}.npz")


def expert_lengths(params: W.LayoutParams | None = None, n: int = T_STAR_LAYOUTS, seed: int = T_STAR_SEED):
    """Mean expert length float64 [19] of every task as the main task over ``n`` layouts of
    ``params`` (default ``train``) from a fixed key, and the expert's success rate [19].
    Computed once per (params, n, seed, package and JAX version): cached for the process and on
    disk (``$CEIL_JAX_CACHE_DIR``, default ``~/.cache/ceil_jax``; delete it to recompute)."""
    import os
    params = W.LayoutParams.train() if params is None else params
    k = (_params_key(params), n, seed)
    if k not in _CACHE:
        path = _disk_path(k)
        try:
            with np.load(path) as f:
                _CACHE[k] = (f["lengths"], f["ok"])
        except (OSError, KeyError, ValueError):
            key = W.stream(jax.random.PRNGKey(seed), "train")
            ok, steps = jax.device_get(_expert_lengths(key, params, n))
            _CACHE[k] = (steps.mean(axis=1).astype(np.float64), ok.mean(axis=1).astype(np.float64))
            try:
                os.makedirs(os.path.dirname(path), exist_ok=True)
                tmp = f"{path}.{os.getpid()}.tmp.npz"
                np.savez(tmp, lengths=_CACHE[k][0], ok=_CACHE[k][1])
                os.replace(tmp, path)
            except OSError:
                pass  # a read-only home: the process cache still holds it
    return _CACHE[k]


def t_star(params: W.LayoutParams | None = None) -> np.ndarray:
    """T*_u for the 19 tasks (SPEC 3): the expert's mean primitive count from an empty inventory.
    Primitives (T* = 1) and [done] (T* = 0) are added by the protocol's decision space."""
    lengths, ok = expert_lengths(params)
    if not np.all(ok == 1.0):
        bad = [T.NAMES[i] for i in np.flatnonzero(ok < 1.0)]
        raise RuntimeError(f"the expert failed some layouts of {bad}; T* would be biased")
    return lengths
