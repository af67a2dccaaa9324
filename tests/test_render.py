"""Tests of ceil_jax.render and the experiments/show_world.py demo."""
from __future__ import annotations

import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import matplotlib.image as mpimg
import numpy as np
import pytest

from ceil_jax import render, rules as R, tasks as T, world as W

ROOT = pathlib.Path(__file__).resolve().parents[1]
PX = 8


def _cells():
    cells = np.full((10, 10), R.BLOCK, np.uint8)
    cells[1:-1, 1:-1] = R.EMPTY
    cells[1, 1:6] = [1, 2, 3, 4, 5]  # tree stone grass pig cow
    cells[2, 1:6] = [6, 7, 8, 9, 10]  # coal iron silver gold diamond
    cells[3, 1:4] = [11, 12, 13]  # lumbershop workspace furnace
    cells[2, 7] = R.BLOCK  # interior rock
    cells[3, 6] = R.WATER
    cells[5, 4] = R.OBJECT_ID["tree"]  # under the agent
    return cells


def hand_state(xp=jnp, agent=(5, 4)):
    inv = np.zeros(R.N_ITEMS, np.uint8)
    inv[R.ITEM_ID["wood"]] = 2
    inv[R.ITEM_ID["stone_pickaxe"]] = 1
    return W.WorldState(cells=xp.asarray(_cells()), agent=xp.asarray(agent, dtype=np.int32),
                        inventory=xp.asarray(inv), task=xp.asarray(T.index("bake_pork"), dtype=np.int32),
                        steps=xp.asarray(7, dtype=np.int32))


EXPECTED = """\
##########
#TSgpc...#
#CIsGD.o.#
#LWF..~..#
#........#
#...@....#
#........#
#........#
#........#
##########
task bake_pork | agent (5, 4) on tree (T)
inventory: wood x2, stone_pickaxe x1 | steps: 7"""


def batch(states):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


def test_ascii_literal():
    assert render.ascii(hand_state()) == EXPECTED
    assert render.ascii(hand_state(np)) == EXPECTED  # NumPy leaves work too


def test_ascii_agent_on_floor_and_empty_inventory():
    s = hand_state(agent=(8, 8)).replace(inventory=jnp.zeros(R.N_ITEMS, jnp.uint8), steps=jnp.int32(0))
    lines = render.ascii(s).splitlines()
    assert lines[8] == "#.......@#"
    assert lines[5] == "#...T....#"  # the tree is visible once the agent leaves it
    assert lines[10] == "task bake_pork | agent (8, 8) on floor"
    assert lines[11] == "inventory: (empty) | steps: 0"


def test_chars_are_distinct():
    assert len(set(render.CHARS.values())) == len(render.CHARS)
    assert render.CODE_CHARS[R.BLOCK] == "o" and render.CHARS["wall"] == "#"
    assert len(render.CODE_CHARS) == R.N_CODES


def test_batched_input_raises():
    b = batch([hand_state(), hand_state()])
    with pytest.raises(ValueError, match="unbatched"):
        render.ascii(b)
    with pytest.raises(ValueError, match="unbatched"):
        render.rgb(b)


def test_rgb_colours_and_agent():
    img = render.rgb(hand_state(), cell_px=PX)
    assert img.shape == (10 * PX, 10 * PX, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, render.rgb(hand_state(np), cell_px=PX))
    cells = _cells()

    def corner(r, c):  # a border pixel of cell (r, c), never covered by the agent
        return tuple(img[r * PX, c * PX])

    def block(r, c):
        return img[r * PX:(r + 1) * PX, c * PX:(c + 1) * PX]

    seen = {}
    for r in range(10):
        for c in range(10):
            b = block(r, c)
            if (r, c) == (5, 4):
                continue
            assert (b == b[0, 0]).all(), (r, c)  # uniform cell
            code = int(cells[r, c])
            ring = r in (0, 9) or c in (0, 9)
            want = render.WALL_COLOUR if ring else render.PALETTE[code]
            assert corner(r, c) == tuple(want), (r, c)
            seen.setdefault(("wall" if ring else code), corner(r, c))
    assert len(seen) == R.N_CODES + 1  # all 16 codes + the wall ring appear ...
    assert len(set(seen.values())) == len(seen)  # ... each in its own colour
    # Agent: its cell differs from floor and from a plain tree; the tree shows at the border and the
    # agent colour at the centre.
    a = block(5, 4)
    assert not np.array_equal(a, block(4, 4)) and not np.array_equal(a, block(1, 1))
    assert corner(5, 4) == tuple(render.PALETTE[R.OBJECT_ID["tree"]])
    assert tuple(a[PX // 2, PX // 2]) == tuple(render.AGENT_COLOUR)
    assert tuple(render.AGENT_COLOUR) not in set(seen.values())


def test_rgb_rejects_tiny_cells():
    with pytest.raises(ValueError, match="cell_px"):
        render.rgb(hand_state(), cell_px=2)


def test_save_png_single(tmp_path):
    path = tmp_path / "one.png"
    render.save_png(path, hand_state(), cell_px=PX)
    back = mpimg.imread(path)
    assert back.shape[:2] == (10 * PX, 10 * PX)
    rgb = np.round(back[..., :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(rgb, render.rgb(hand_state(), cell_px=PX))


def test_save_png_batched_and_list(tmp_path):
    s0 = hand_state()
    s1 = W.step(s0, R.UP)
    s2 = W.step(s1, R.LEFT)
    side, pad = 10 * PX, 2
    render.save_png(tmp_path / "row.png", batch([s0, s1, s2]), cell_px=PX, pad=pad)
    back = mpimg.imread(tmp_path / "row.png")
    assert back.shape[:2] == (side, 3 * side + 2 * pad)
    rgb = np.round(back[..., :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(rgb[:, side + pad:2 * side + pad], render.rgb(s1, cell_px=PX))
    assert (rgb[:, side:side + pad] == 255).all()  # white gap between frames

    render.save_png(tmp_path / "grid.png", [s0, s1, s2], cell_px=PX, ncols=2, pad=pad)
    back = mpimg.imread(tmp_path / "grid.png")
    assert back.shape[:2] == (2 * side + pad, 2 * side + pad)
    rgb = np.round(back[..., :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(rgb[side + pad:, :side], render.rgb(s2, cell_px=PX))
    assert (rgb[side + pad:, side + pad:] == 255).all()  # empty fourth slot


def test_unstack():
    s0 = hand_state()
    s1 = W.step(s0, R.UP)
    s2 = W.step(s1, R.PICKUP)
    frames = render.unstack(batch([s1, s2]))
    assert len(frames) == 2 and render.ascii(frames[0]) == render.ascii(s1) and render.ascii(frames[1]) == render.ascii(s2)


def test_show_world_cli(tmp_path):
    out, film = tmp_path / "w.png", tmp_path / "f.png"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "show_world.py"), "--seed", "1",
         "--out", str(out), "--film", str(film)],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "expert succeeded in" in proc.stdout
    assert "USE_1[furnace]" in proc.stdout  # bake_pork ends at the furnace
    assert out.exists() and film.exists()
    assert mpimg.imread(out).shape[:2] == (240, 240)
    assert mpimg.imread(film).shape[1] > 240
