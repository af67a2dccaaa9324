"""Layout invariants over 10,000 layouts per named distribution (SPEC 1), checked with NumPy."""
import jax
import numpy as np
import pytest

from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax import world as W

N = 10_000

# Hand-derived needs of the main tasks (SPEC 2 trees walked by hand from an empty inventory).
HAND_NEEDS = {
    "bake_pork": {"tree": 3, "stone": 2, "grass": 1, "pig": 1, "coal": 1},
    "bake_beef": {"tree": 3, "stone": 2, "grass": 1, "cow": 1, "coal": 1},
    "smelt_silver": {"tree": 2, "stone": 1, "coal": 2, "iron": 1, "silver": 1},
}


@pytest.mark.parametrize("task", sorted(HAND_NEEDS))
def test_required_counts_match_hand_derivation(task):
    got = {R.OBJECTS[c - 1]: int(n) for c, n in enumerate(T.REQUIRED[T.index(task)]) if n}
    assert got == HAND_NEEDS[task]


_batch_reset = jax.jit(jax.vmap(W.reset, in_axes=(0, 0, None)))


def _layouts(name, seed):
    params = W.layout_params(name)
    key = W.stream(jax.random.PRNGKey(seed), "eval" if name == "eval" else "train")
    keys = jax.random.split(key, N)
    tasks = np.array([T.index(t) for t in T.MAIN_TASKS])[np.arange(N) % 3]
    return params, tasks, jax.device_get(_batch_reset(keys, tasks, params))


def _connected_numpy(free):
    """bool [N] whether the True cells of each free [N, 10, 10] form one 4-connected region."""
    n = free.shape[0]
    flat = free.reshape(n, -1)
    reach = np.zeros_like(flat)
    reach[np.arange(n), flat.argmax(1)] = True
    reach = reach.reshape(free.shape)
    for _ in range(R.N_INTERIOR):
        grown = reach.copy()
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown[:, :, 1:] |= reach[:, :, :-1]
        grown[:, :, :-1] |= reach[:, :, 1:]
        reach = grown & free
    return (reach == free).all(axis=(1, 2))


RANGES = {"train": ((1, 3), (1, 3), 1), "eval": ((1, 3), (1, 3), 1), "shifted": ((4, 6), (3, 5), 2)}


@pytest.mark.parametrize("name", W.DISTRIBUTIONS)
def test_layout_invariants(name):
    params, tasks, s = _layouts(name, seed=7)
    cells = np.asarray(s.cells).astype(int)
    interior = cells[:, 1:-1, 1:-1]
    ring = np.ones((10, 10), bool)
    ring[1:-1, 1:-1] = False
    assert (cells[:, ring] == R.BLOCK).all(), "outer ring must be wall"
    (rlo, rhi), (wlo, whi), mult = RANGES[name]
    rocks = (interior == R.BLOCK).sum((1, 2))
    water = (interior == R.WATER).sum((1, 2))
    assert rocks.min() == rlo and rocks.max() == rhi
    assert water.min() == wlo and water.max() == whi
    free = cells < R.BLOCK
    assert _connected_numpy(free).all(), "free cells must be 4-connected"
    # stations exactly once; task objects present; extras within the distractor maxima
    counts = np.stack([(cells == c).sum((1, 2)) for c in range(R.N_OBJECTS + 1)], 1)
    for st in R.STATIONS:
        assert (counts[:, st] == 1).all()
    need = T.REQUIRED[tasks]
    assert (counts[:, 1:] >= need[:, 1:]).all(), "required objects missing"
    maxima = np.zeros(R.N_OBJECTS + 1, int)
    for obj, m in R.DISTRACTOR_MAX.items():
        maxima[R.OBJECT_ID[obj]] = m * mult
    extra = counts - need
    extra[:, list(R.STATIONS)] = 0
    extra[:, 0] = 0
    assert (extra <= maxima).all()
    # every extra count 0..max occurs (uniform draws): no object is lost to a collision
    for c in range(1, 11):
        assert set(np.unique(extra[:, c])) == set(range(maxima[c] + 1)), R.OBJECTS[c - 1]
    # the mean number of objects matches needs + 3 stations + mean of uniform extras
    expect = need.sum(1).mean() + 3 + maxima.sum() / 2
    assert abs(counts[:, 1:].sum(1).mean() - expect) < 0.1
    # the agent stands on a free, object-free cell inside the ring
    ar, ac = np.asarray(s.agent).T
    assert ((ar >= 1) & (ar <= 8) & (ac >= 1) & (ac <= 8)).all()
    assert (cells[np.arange(N), ar, ac] == R.EMPTY).all()
    assert (np.asarray(s.inventory) == 0).all() and (np.asarray(s.steps) == 0).all()
    assert (np.asarray(s.task) == tasks).all()


def test_layouts_differ_between_keys_and_streams():
    p = W.LayoutParams.train()
    base = jax.random.PRNGKey(0)
    a = W.reset(W.stream(base, "train"), 9, p)
    b = W.reset(W.stream(base, "eval"), 9, p)
    c = W.reset(W.stream(base, "train"), 9, p)
    assert not np.array_equal(a.cells, b.cells)
    assert np.array_equal(a.cells, c.cells) and np.array_equal(a.agent, c.agent)


def test_fallback_draw_is_connected_when_rejection_never_succeeds():
    """With one try, every layout comes from the safe pattern and is still valid."""
    p = W.LayoutParams.make(rocks=(6, 8), water=(5, 8), tries=1)
    keys = jax.random.split(jax.random.PRNGKey(3), 500)
    s = jax.device_get(jax.jit(jax.vmap(W.reset, in_axes=(0, None, None)))(keys, 9, p))
    cells = np.asarray(s.cells).astype(int)
    assert _connected_numpy(cells < R.BLOCK).all()
    obst = (cells[:, 1:-1, 1:-1] >= R.BLOCK)
    rows, cols = np.nonzero(obst.any(0))
    assert (rows % 2 == 1).all() and (cols % 2 == 1).all(), "fallback uses odd-odd interior cells"


@pytest.mark.parametrize("kwargs, match", [
    (dict(rocks=(3, 1)), "rocks range"),
    (dict(water=(-1, 2)), "water range"),
    (dict(extras={"tree": (2, 1)}), "distractor ranges"),
    (dict(extras={"dragon": (0, 1)}), "unknown distractor"),
    (dict(rocks=(10, 10), water=(10, 10)), "at most 16 obstacles"),
    (dict(rocks=(8, 8), water=(8, 8), extras={"tree": (0, 20), "stone": (0, 20)}), "cannot fit"),
    (dict(tries=0), "tries"),
])
def test_bad_layout_params_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        W.LayoutParams.make(**kwargs)


def test_unknown_distribution_and_task_names_raise():
    with pytest.raises(ValueError, match="allowed: train, eval, shifted"):
        W.layout_params("test")
    with pytest.raises(ValueError, match="allowed: get_wood"):
        T.index("bake_bread")
    with pytest.raises(ValueError, match="out of range"):
        T.resolve(19)
