"""Pytree helpers shared by the protocol, the trainer and the evaluator."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def where(mask, a, b):
    """Leaf-wise ``mask ? a : b`` for pytrees whose leaves share ``mask``'s leading axes
    (``mask`` bool [*lead], leaves [*lead, ...])."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)
