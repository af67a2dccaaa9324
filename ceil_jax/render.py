"""Text and picture views of a Mining world (SPEC 1), for debugging, docs and demos.

Pure NumPy on the host: every function accepts a ``WorldState`` whose leaves are JAX or NumPy
arrays and converts them with ``np.asarray``.  ``ascii`` and ``rgb`` take one unbatched world;
``save_png`` and ``filmstrip`` also take a batched state (leading axis) or a list of states.

Characters (``CHARS``, by name; ``CODE_CHARS``, by cell code)::

    .  floor      #  wall (outer ring)   o  rock (interior block)   ~  water    @  agent
    T  tree       S  stone     g  grass     p  pig      c  cow      C  coal     I  iron
    s  silver     G  gold      D  diamond   L  lumbershop   W  workspace    F  furnace
"""
from __future__ import annotations

import numpy as np

from . import rules as R
from . import tasks as T

# --- Characters ---------------------------------------------------------------------------------
CHARS: dict[str, str] = {
    "floor": ".", "wall": "#", "rock": "o", "water": "~", "agent": "@",
    "tree": "T", "stone": "S", "grass": "g", "pig": "p", "cow": "c", "coal": "C", "iron": "I",
    "silver": "s", "gold": "G", "diamond": "D", "lumbershop": "L", "workspace": "W", "furnace": "F",
}
# Name of each cell code 0..15 (code 14 is a wall on the outer ring and a rock inside it).
CODE_NAMES: tuple[str, ...] = ("floor",) + R.OBJECTS + ("rock", "water")
CODE_CHARS: tuple[str, ...] = tuple(CHARS[n] for n in CODE_NAMES)

# --- Colours (RGB uint8) ------------------------------------------------------------------------
COLOURS: dict[str, tuple[int, int, int]] = {
    "floor": (236, 226, 198),
    "wall": (60, 60, 70),
    "rock": (100, 88, 78),
    "water": (60, 130, 220),
    "tree": (30, 120, 40),
    "stone": (170, 170, 170),
    "grass": (150, 215, 90),
    "pig": (250, 160, 190),
    "cow": (120, 75, 40),
    "coal": (25, 25, 25),
    "iron": (205, 150, 110),
    "silver": (215, 225, 240),
    "gold": (245, 200, 20),
    "diamond": (60, 230, 230),
    "lumbershop": (180, 120, 60),
    "workspace": (140, 90, 190),
    "furnace": (230, 100, 20),
    "agent": (220, 20, 40),
}
# Colour of each cell code 0..15 (code 14 as rock; the outer ring is drawn with WALL_COLOUR).
PALETTE = np.array([COLOURS[n] for n in CODE_NAMES], np.uint8)  # [16, 3]
WALL_COLOUR = np.array(COLOURS["wall"], np.uint8)
AGENT_COLOUR = np.array(COLOURS["agent"], np.uint8)
_OUTLINE = np.zeros(3, np.uint8)

_RING = np.zeros((R.SIZE, R.SIZE), bool)
_RING[[0, -1], :] = _RING[:, [0, -1]] = True


def _host(state):
    """(cells uint8 [10, 10], agent int [2], inventory [19], task, steps) of one unbatched world."""
    cells = np.asarray(state.cells)
    agent = np.asarray(state.agent)
    if cells.ndim != 2 or agent.ndim != 1:
        raise ValueError(
            f"expected one unbatched WorldState (cells [10, 10], agent [2]); got cells "
            f"{tuple(cells.shape)}, agent {tuple(agent.shape)}. For a batch, pick one world "
            f"(world.take(states, i)) or use render.unstack / save_png")
    if cells.shape != (R.SIZE, R.SIZE) or agent.shape != (2,):
        raise ValueError(f"cells must be [{R.SIZE}, {R.SIZE}] and agent [2]; got {tuple(cells.shape)}, "
                         f"{tuple(agent.shape)}")
    if cells.max() >= R.N_CODES:
        raise ValueError(f"cell codes must be 0..{R.N_CODES - 1}; got {int(cells.max())}")
    r, c = (int(v) for v in agent)
    if not (0 <= r < R.SIZE and 0 <= c < R.SIZE):
        raise ValueError(f"agent {(r, c)} lies outside the {R.SIZE} x {R.SIZE} grid")
    return cells.astype(np.int64), (r, c), np.asarray(state.inventory), np.asarray(state.task), np.asarray(state.steps)


def cell_name(cells, r: int, c: int) -> str:
    """Name of what cell (r, c) holds: floor, an object, wall (outer ring), rock or water."""
    code = int(np.asarray(cells)[r, c])
    if code == R.BLOCK and _RING[r, c]:
        return "wall"
    return CODE_NAMES[code]


def inventory_text(inventory) -> str:
    """Nonzero inventory items by name, e.g. ``'wood x1, stone_pickaxe x1'``, or ``'(empty)'``."""
    inv = np.asarray(inventory)
    items = [f"{R.ITEMS[j]} x{int(inv[j])}" for j in np.flatnonzero(inv)]
    return ", ".join(items) if items else "(empty)"


def ascii(state) -> str:
    """Text view of one world: 10 grid rows (see ``CHARS``; the agent '@' hides the cell under it),
    then ``task ... | agent (r, c) on <what is under it>``, then ``inventory: ... | steps: n``."""
    cells, (ar, ac), inv, task, steps = _host(state)
    rows = []
    for r in range(R.SIZE):
        line = [CHARS["agent"] if (r, c) == (ar, ac) else CHARS[cell_name(cells, r, c)] for c in range(R.SIZE)]
        rows.append("".join(line))
    under = cell_name(cells, ar, ac)
    under = under if under == "floor" else f"{under} ({CHARS[under]})"
    t = int(task)
    tname = T.NAMES[t] if 0 <= t < T.N_TASKS else f"#{t}"
    rows.append(f"task {tname} | agent ({ar}, {ac}) on {under}")
    rows.append(f"inventory: {inventory_text(inv)} | steps: {int(steps)}")
    return "\n".join(rows)


def rgb(state, cell_px: int = 16) -> np.ndarray:
    """Colour picture uint8 [10 * cell_px, 10 * cell_px, 3] of one world.

    Each cell is filled with its code's ``PALETTE`` colour (the outer ring with ``WALL_COLOUR``);
    the agent is a disc (``AGENT_COLOUR``, dark outline) inset in its cell, so a band of the cell's
    own colour (the object under the agent) stays visible at the cell's border.  Needs cell_px >= 4.
    """
    if int(cell_px) != cell_px or cell_px < 4:
        raise ValueError(f"cell_px must be an integer >= 4; got {cell_px!r}")
    cell_px = int(cell_px)
    cells, (ar, ac), _, _, _ = _host(state)
    colour = PALETTE[cells]  # [10, 10, 3]
    colour[_RING & (cells == R.BLOCK)] = WALL_COLOUR
    img = np.repeat(np.repeat(colour, cell_px, 0), cell_px, 1)
    # Agent disc: radius leaves a margin of ~cell_px / 5 (at least one pixel) of the cell visible.
    yy, xx = np.mgrid[0:cell_px, 0:cell_px] + 0.5
    d = np.hypot(yy - cell_px / 2, xx - cell_px / 2)
    radius = cell_px / 2 - max(1, round(cell_px / 5))
    block = img[ar * cell_px:(ar + 1) * cell_px, ac * cell_px:(ac + 1) * cell_px]
    block[d <= radius] = _OUTLINE if cell_px >= 8 else AGENT_COLOUR
    block[d <= (radius - 1 if cell_px >= 8 else radius)] = AGENT_COLOUR
    return img


def unstack(states) -> list:
    """A list of unbatched states from a batched WorldState (leading axis), a list of states, or
    one state (a one-element list).  Leaves become NumPy arrays."""
    if isinstance(states, (list, tuple)):
        out = []
        for s in states:
            out.extend(unstack(s))
        return out
    cells = np.asarray(states.cells)
    if cells.ndim == 2:
        return [type(states)(**{f: np.asarray(getattr(states, f)) for f in _FIELDS})]
    if cells.ndim != 3:
        raise ValueError(f"expected a WorldState with cells [10, 10] or [n, 10, 10]; got {tuple(cells.shape)}")
    leaves = {f: np.asarray(getattr(states, f)) for f in _FIELDS}
    return [type(states)(**{f: v[i] for f, v in leaves.items()}) for i in range(cells.shape[0])]


_FIELDS = ("cells", "agent", "inventory", "task", "steps")


def filmstrip(states, cell_px: int = 16, ncols: int | None = None, pad: int | None = None) -> np.ndarray:
    """Frames of ``states`` (see ``unstack``) tiled row-major in a grid of ``ncols`` columns
    (default: all in one row, at most 10 per row), separated by ``pad`` white pixels (default
    cell_px // 4, at least 1).  uint8 [rows * H + (rows - 1) * pad, ncols * W + (ncols - 1) * pad, 3]
    with H = W = 10 * cell_px.  A single state gives exactly ``rgb(state, cell_px)``."""
    frames = [rgb(s, cell_px) for s in unstack(states)]
    if not frames:
        raise ValueError("no states to draw")
    n = len(frames)
    if n == 1:
        return frames[0]
    ncols = min(n, 10) if ncols is None else int(ncols)
    if ncols < 1:
        raise ValueError(f"ncols must be >= 1; got {ncols}")
    ncols = min(ncols, n)
    pad = max(1, cell_px // 4) if pad is None else int(pad)
    if pad < 0:
        raise ValueError(f"pad must be >= 0; got {pad}")
    nrows = -(-n // ncols)
    h, w = frames[0].shape[:2]
    out = np.full((nrows * h + (nrows - 1) * pad, ncols * w + (ncols - 1) * pad, 3), 255, np.uint8)
    for i, f in enumerate(frames):
        r, c = divmod(i, ncols)
        out[r * (h + pad):r * (h + pad) + h, c * (w + pad):c * (w + pad) + w] = f
    return out


def save_png(path, state_or_states, cell_px: int = 16, ncols: int | None = None, pad: int | None = None):
    """Write a PNG of one state, or a filmstrip (see ``filmstrip``) of a batched state or a list of
    states.  Returns the image array that was written."""
    import matplotlib.image as mpimg  # lazy: keeps ``import ceil_jax`` light

    img = filmstrip(state_or_states, cell_px, ncols, pad)
    mpimg.imsave(path, img, format="png")
    return img
