"""Pytree helpers shared by the protocol, the trainer and the evaluator."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def where(mask, a, b):
    """Leaf-wise ``mask ? a : b`` for pytrees whose leaves share ``mask``'s leading axes
    (``mask`` bool [*lead], leaves [*lead, ...])."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)


def cond_or_zeros(fn, flag, *args):
    """``fn(*args)``, or where ``flag`` (a bool scalar, None: always) is False, zeros of its
    output's shapes with none of its arithmetic: ``lax.cond`` runs one branch on XLA:CPU."""
    if flag is None:
        return fn(*args)
    zeros = lambda *_: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *args))  # noqa: E731
    return jax.lax.cond(flag, fn, zeros, *args)
