"""Bitboards: a [10, 10] bool grid packed as uint32 [10] rows (bit c = column c).

Flood fills and BFS relaxations run on these: one relaxation step is a few shifts and ORs on ten
words instead of a hundred-cell min-plus, which is what makes the oracle cheap under vmap.
"""
from __future__ import annotations

import jax.numpy as jnp

from .rules import SIZE

_COLUMN_BITS = (jnp.uint32(1) << jnp.arange(SIZE, dtype=jnp.uint32))  # [10]


def pack(mask):
    """bool [..., 10, 10] -> uint32 [..., 10]."""
    return jnp.sum(jnp.where(mask, _COLUMN_BITS, jnp.uint32(0)), axis=-1, dtype=jnp.uint32)


def unpack(rows):
    """uint32 [..., 10] -> bool [..., 10, 10]."""
    return (rows[..., None] & _COLUMN_BITS) != 0


def spread(rows, passable):
    """One 4-neighbour dilation of ``rows`` restricted to ``passable`` (both uint32 [10])."""
    zero = jnp.zeros((1,), jnp.uint32)
    down = jnp.concatenate([zero, rows[:-1]])  # row r receives row r-1
    up = jnp.concatenate([rows[1:], zero])
    horiz = (rows << 1) | (rows >> 1)
    return (rows | horiz | up | down) & passable
