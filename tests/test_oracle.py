"""The oracle (SPEC 3): BFS fields and expert moves against a plain-Python BFS, hand-written
valid chains, the expert's success and calibration, and the T* table."""
from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ceil_jax import oracle as O
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax import world as W

I = R.ITEM_ID
N = T.index


def _bfs(cells, code):
    """Plain-Python multi-source BFS distance [10][10] (UNREACHABLE where none)."""
    dist = [[O.UNREACHABLE] * 10 for _ in range(10)]
    q = deque()
    for r in range(10):
        for c in range(10):
            if cells[r][c] == code and cells[r][c] < R.BLOCK:
                dist[r][c] = 0
                q.append((r, c))
    while q:
        r, c = q.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if cells[rr][cc] < R.BLOCK and dist[rr][cc] > dist[r][c] + 1:
                dist[rr][cc] = dist[r][c] + 1
                q.append((rr, cc))
    return dist


def _layouts(n, seed, name="train"):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    tasks = jnp.asarray(np.array([9, 11, 16])[np.arange(n) % 3])
    return jax.device_get(jax.vmap(W.reset, in_axes=(0, 0, None))(keys, tasks, W.layout_params(name)))


_field = jax.jit(jax.vmap(O.distance_field, in_axes=(0, None)))
_prim = jax.jit(jax.vmap(O.expert_primitive, in_axes=(0, 0, None)))


@pytest.mark.parametrize("name", ["train", "shifted"])
def test_distance_field_and_expert_move_match_python_bfs(name):
    s = _layouts(60, seed=1, name=name)
    cells = np.asarray(s.cells).astype(int)
    for task in (N("get_wood"), N("get_coal"), N("bake_pork"), N("get_diamond")):
        code = int(T.OWN_OBJECT[task])
        fields = np.asarray(_field(s.cells, code))
        moves = np.asarray(_prim(s.cells, s.agent, task))
        for b in range(len(cells)):
            ref = np.array(_bfs(cells[b].tolist(), code))
            free = cells[b] < R.BLOCK
            np.testing.assert_array_equal(fields[b][free], ref[free])
            r, c = s.agent[b]
            if cells[b][r][c] == code:
                assert moves[b] == T.OWN_ACTION[task]
            else:
                nd = [ref[r + dr][c + dc] if cells[b][r + dr][c + dc] < R.BLOCK else O.UNREACHABLE
                      for dr, dc in R.MOVES]
                assert moves[b] == int(np.argmin(nd)), (b, nd)  # first minimum: UP, DOWN, LEFT, RIGHT


def _state(inventory=(), agent=(4, 4), objects=()):
    cells = np.full((10, 10), R.BLOCK, np.uint8)
    cells[1:-1, 1:-1] = 0
    for (r, c), name in objects:
        cells[r, c] = R.OBJECT_ID[name]
    inv = np.zeros(R.N_ITEMS, np.uint8)
    for name, n in dict(inventory).items():
        inv[I[name]] = n
    return W.WorldState(cells=jnp.asarray(cells), agent=jnp.asarray(agent, jnp.int32),
                        inventory=jnp.asarray(inv), task=jnp.int32(9), steps=jnp.int32(0))


def _chain(task, inventory, base=0, **kw):
    chain, length, action, sat = jax.jit(O.valid_chain)(_state(inventory, **kw), N(task), base)
    chain = [T.NAMES[int(x)] for x in np.asarray(chain) if x >= 0]
    assert len(chain) == int(length)
    return chain, int(action), bool(sat)


# (task, inventory) -> chain from most to least abstract (hand-walked through SPEC 2's tree)
CASES = [
    ("bake_pork", {}, ["get_coal", "make_stone_pickaxe", "get_stone"]),
    ("bake_pork", {"stone": 1}, ["get_coal", "make_stone_pickaxe", "make_stick", "get_wood"]),
    ("bake_pork", {"stone": 1, "wood": 1}, ["get_coal", "make_stone_pickaxe", "make_stick"]),
    ("bake_pork", {"stone": 1, "stick": 1}, ["get_coal", "make_stone_pickaxe"]),
    ("bake_pork", {"stone_pickaxe": 1}, ["get_coal"]),
    ("bake_pork", {"stone_pickaxe": 1, "coal": 1}, ["hit_pig", "make_arrow", "get_wood"]),
    ("bake_pork", {"coal": 1, "wood": 1}, ["hit_pig", "make_arrow", "get_stone"]),
    ("bake_pork", {"coal": 1, "arrow": 1}, ["hit_pig", "make_bow", "get_wood"]),
    ("bake_pork", {"coal": 1, "arrow": 1, "wood": 1}, ["hit_pig", "make_bow", "get_string"]),
    ("bake_pork", {"coal": 1, "arrow": 1, "bow": 1}, ["hit_pig"]),
    ("bake_pork", {"coal": 1, "pork": 1}, []),
    # a pickaxe is a tool: it stays in the copy and serves both pickaxe children
    ("smelt_silver", {"stone_pickaxe": 1, "coal": 1},
     ["get_silver", "make_iron_pickaxe", "smelt_iron", "get_iron"]),
    # coal is a material: the root's get_coal takes it, so smelt_iron needs a second one
    ("smelt_silver", {"stone_pickaxe": 1, "coal": 1, "iron_ore": 1},
     ["get_silver", "make_iron_pickaxe", "smelt_iron", "get_coal"]),
    ("smelt_silver", {"stone_pickaxe": 1, "coal": 2, "iron_ore": 1},
     ["get_silver", "make_iron_pickaxe", "smelt_iron"]),
    ("smelt_silver", {"coal": 1, "iron": 1, "wood": 1},
     ["get_silver", "make_iron_pickaxe", "make_stick"]),
    ("make_stone_pickaxe", {}, ["get_stone"]),
    ("get_wood", {}, []),
]


@pytest.mark.parametrize("task, inv, expected", CASES)
def test_valid_chain_hand_cases(task, inv, expected):
    chain, _, _ = _chain(task, inv)
    assert chain == expected


def test_paper_example_and_expert_action():
    """Fresh bake_pork: chain [get_coal, make_stone_pickaxe, get_stone]; a* walks to the stone."""
    objects = [((4, 6), "stone"), ((2, 2), "tree")]
    chain, action, sat = _chain("bake_pork", {}, objects=objects)
    assert chain == ["get_coal", "make_stone_pickaxe", "get_stone"] and not sat
    assert action == R.ACTION_ID["RIGHT"]
    _, action, _ = _chain("bake_pork", {}, agent=(4, 6), objects=objects)
    assert action == R.ACTION_ID["PICKUP"]
    _, action, _ = _chain("bake_pork", {"coal": 1, "pork": 1}, agent=(3, 3), objects=[((3, 3), "furnace")])
    assert action == R.ACTION_ID["USE_1"]
    # ties go UP first: a tree at equal distance above and to the left
    _, action, _ = _chain("get_wood", {}, agent=(4, 4), objects=[((2, 4), "tree"), ((4, 2), "tree")])
    assert action == R.ACTION_ID["UP"]
    _, action, _ = _chain("get_wood", {}, agent=(4, 4), objects=[((6, 4), "tree"), ((4, 2), "tree")])
    assert action == R.ACTION_ID["DOWN"]


def test_satisfaction_is_relative_to_the_count_at_push():
    assert _chain("get_wood", {"wood": 1}, base=0)[2]
    assert not _chain("get_wood", {"wood": 1}, base=1)[2]
    assert _chain("get_wood", {"wood": 2}, base=1)[2]
    assert _chain("bake_pork", {"baked_pork": 1})[2]


_jit_chain_of = jax.jit(O.chain_of)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 2), min_size=R.N_ITEMS, max_size=R.N_ITEMS), st.integers(0, T.N_TASKS - 1))
def test_jax_chain_walk_matches_numpy_walk(inv, task):
    chain, length, deepest = _jit_chain_of(jnp.asarray(inv, jnp.uint8), task)
    ref_chain, ref_deepest = T.chain_walk(inv, task)
    assert [int(x) for x in np.asarray(chain)[: int(length)]] == ref_chain
    assert (np.asarray(chain)[int(length):] == -1).all()
    assert int(deepest) == ref_deepest


_solve = jax.jit(jax.vmap(O.solve, in_axes=(0, None, None, None)))


@pytest.mark.parametrize("task, lo, hi", [("bake_pork", 60, 80), ("bake_beef", 55, 85), ("smelt_silver", 55, 95)])
def test_expert_solves_every_layout(task, lo, hi, capsys):
    keys = jax.random.split(jax.random.PRNGKey(11), 10_000)
    ok, steps = jax.device_get(_solve(keys, N(task), W.LayoutParams.train(), 1000))
    assert ok.all(), f"expert failed {np.sum(~ok)} layouts"
    with capsys.disabled():
        print(f"\n[expert] {task}: mean {steps.mean():.2f} steps (min {steps.min()}, max {steps.max()}) over 10,000 layouts")
    assert lo <= steps.mean() <= hi


def test_expert_solves_shifted_layouts():
    keys = jax.random.split(jax.random.PRNGKey(12), 2000)
    for task in T.MAIN_TASKS:
        ok, _ = jax.device_get(_solve(keys, N(task), W.LayoutParams.shifted(), 1000))
        assert ok.all()


def test_t_star_table():
    ts = O.t_star()
    assert ts.shape == (T.N_TASKS,)
    leaf = [N(t) for t in ("get_wood", "get_stone", "get_string")]
    assert (ts[leaf] >= 1).all() and (ts[leaf] < 10).all()
    # a task takes longer than each of its children (it has to do them and then its own step)
    for t in range(T.N_TASKS):
        for c in T.CHILDREN[t]:
            if c >= 0:
                assert ts[t] > ts[c], (T.NAMES[t], T.NAMES[c])
    assert 60 <= ts[N("bake_pork")] <= 80


def test_t_star_is_computed_once_per_distribution_and_cached_on_disk(monkeypatch, tmp_path):
    """The expert's rollouts (replaced here by a counting stand-in) run once per layout
    distribution: later calls get the process's copy, a new process reads the disk copy, and an
    unreadable disk copy is recomputed.  T* is refused where the expert failed a layout."""
    monkeypatch.setenv(O.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(O, "_CACHE", {})
    calls = []

    def fake_lengths(key, params, n):
        calls.append(n)
        steps = np.arange(1, T.N_TASKS + 1)[:, None] * len(calls) + np.zeros((1, n), np.int32)
        return np.ones((T.N_TASKS, n), bool), steps

    monkeypatch.setattr(O, "_expert_lengths", fake_lengths)
    ts = O.t_star()
    np.testing.assert_array_equal(ts, np.arange(1, T.N_TASKS + 1))
    assert calls == [O.T_STAR_LAYOUTS] and O.t_star() is ts and O.t_star(W.LayoutParams.train()) is ts
    assert len(list(tmp_path.iterdir())) == 1
    O._CACHE.clear()  # a new process: the disk copy
    np.testing.assert_array_equal(O.t_star(), ts)
    assert len(calls) == 1
    shifted = O.t_star(W.LayoutParams.shifted())  # another distribution: computed, cached apart
    assert len(calls) == 2 and not np.array_equal(shifted, ts) and len(list(tmp_path.iterdir())) == 2
    for f in tmp_path.iterdir():
        f.write_bytes(b"not an npz")
    O._CACHE.clear()
    np.testing.assert_array_equal(O.t_star(), 3 * np.arange(1, T.N_TASKS + 1))
    assert len(calls) == 3

    def failing(key, params, n):
        ok, steps = fake_lengths(key, params, n)
        ok[N("get_coal"), 0] = False  # one failed layout
        return ok, steps

    monkeypatch.setattr(O, "_expert_lengths", failing)
    O._CACHE.clear()
    with pytest.raises(RuntimeError, match="get_coal"):
        O.t_star(W.LayoutParams.make(rocks=(0, 1)))


def test_t_star_and_the_episode_caps_come_from_the_training_layouts():
    """A learner trained on shifted layouts gets T* and the caps of the expert on shifted layouts
    (more obstacles and distractors change its mean length), not those of the train layouts."""
    from ceil_jax import Config
    from ceil_jax import protocol as P

    train, shifted = O.t_star(), O.t_star(W.LayoutParams.shifted())
    caps = set()
    for layout, ts in (("train", train), ("shifted", shifted)):
        proto = P.make(Config(layout=layout, n_worlds=2))
        np.testing.assert_allclose(proto.t_star[: T.N_TASKS], ts, rtol=1e-6)
        assert proto.episode_cap == round(4 * ts[N("bake_pork")]) == proto.exec_cap
        assert proto.decision_cap == 2 * proto.episode_cap
        caps.add(proto.episode_cap)
    assert len(caps) == 2  # the two distributions give different caps, so the test tells them apart
