"""Recycling dormant units (ReDo, Sokar et al. 2023; issue 48's remedy for encoders that go
quiet and never recover).

A hidden unit is *dormant* on a batch when its mean absolute activation (after its ReLU, over the
batch and, for a convolution, every cell) is at most ``threshold`` times the mean of that over its
layer.  Recycling it draws its incoming weights afresh from the network's kernel initialiser
(bias 0; under ``norm='layer'`` its LayerNorm scale 1 and bias 0), zeroes its outgoing weights and
resets the Adam moments of every entry it touched.  Without LayerNorm the network's output on
the batch is unchanged (a dormant unit's activation there is 0 at threshold 0, and it reaches
nothing any more); with it, the fresh unit shifts its layer's normalisation statistics.

The hidden ReLU layers of ``network.QNetwork``: every convolution ``Conv_k`` (its outgoing
weights: the next convolution's input channel, or for the last one its 16 cells' rows of the
flattening ``Dense_0``) and the 256-unit ``Dense_1`` (outgoing: the rows of the Q head
``Dense_2``, the success head ``Dense_3`` and, with ``jcom='head'``, ``Dense_com``).  ``Dense_0``
has no ReLU and is not a layer of units here.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from . import replay as RB
from . import trees
from . import world as W

CELLS = 16  # the 4 x 4 map the last convolution's channels are flattened from


class Layer(NamedTuple):
    """One hidden ReLU layer: the module whose output its units are, the module that enters the
    ReLU (its LayerNorm, or itself), and where its units' outgoing weights are: (module, how the
    unit index addresses that module's kernel: 'in' its input axis, 'cells' 16 cells x channels)."""

    name: str
    pre: str
    norm: str | None
    out: tuple[tuple[str, str], ...]


def layers(net) -> tuple[Layer, ...]:
    """The hidden ReLU layers of ``net`` (a ``network.QNetwork``) in order."""
    n = len(net.encoder)
    ln = net.norm == "layer"
    out = []
    for k in range(n):
        nxt = ((f"Conv_{k + 1}", "in"),) if k < n - 1 else (("Dense_0", "cells"),)
        out.append(Layer(f"Conv_{k}", f"LayerNorm_{k}" if ln else f"Conv_{k}", f"LayerNorm_{k}" if ln else None, nxt))
    heads = (("Dense_2", "in"), ("Dense_3", "in")) + ((("Dense_com", "in"),) if net.jcom == "head" else ())
    out.append(Layer("Dense_1", f"LayerNorm_{n}" if ln else "Dense_1", f"LayerNorm_{n}" if ln else None, heads))
    return tuple(out)


def activations(net, params, grid, inventory, intention) -> dict:
    """{layer name: its units' activations after the ReLU, [B, ..., units]} on a batch."""
    _, state = net.apply({"params": params}, grid, inventory, intention, capture_intermediates=True,
                         mutable=["intermediates"])
    inter = state["intermediates"]
    return {lay.name: jax.nn.relu(inter[lay.pre]["__call__"][0]) for lay in layers(net)}


def scores(act) -> jax.Array:
    """ReDo's score of each unit, float32 [units]: its mean |activation| over every axis but the
    last, over the layer's mean of that (0 for every unit of a layer that is silent throughout)."""
    a = jnp.mean(jnp.abs(act), axis=tuple(range(act.ndim - 1)))
    m = jnp.mean(a)
    return jnp.where(m > 0, a / jnp.where(m > 0, m, 1.0), 0.0)


def dormant(acts: dict, threshold) -> dict:
    """{layer name: bool [units]}: the units whose score is at most ``threshold``."""
    return {name: scores(a) <= threshold for name, a in acts.items()}


def _outgoing(kernel, unit, how: str):
    """A bool mask of ``kernel``'s entries fed by the units ``unit`` (bool [units])."""
    if how == "cells":  # [16 * C, out], rows ordered (cell, channel)
        rows = jnp.tile(unit, CELLS)
        return jnp.broadcast_to(rows[:, None], kernel.shape)
    axis = kernel.ndim - 2  # the input axis of a conv [kh, kw, in, out] or dense [in, out] kernel
    shape = [1] * kernel.ndim
    shape[axis] = unit.shape[0]
    return jnp.broadcast_to(unit.reshape(shape), kernel.shape)


def recycle_params(net, params, dead: dict, key):
    """(params, mask): ``params`` with the units ``dead`` ({layer: bool [units]}) recycled, and
    a tree of bool masks (params' structure) of every entry that was set."""
    init = getattr(jax.nn.initializers, net.kernel_init)()
    new = {module: dict(p) for module, p in params.items()}
    mask = {module: {k: jnp.zeros(x.shape, bool) for k, x in p.items()} for module, p in params.items()}
    for lay, k in zip(layers(net), jax.random.split(key, len(layers(net)))):
        unit = dead[lay.name]
        kern = new[lay.name]["kernel"]  # (its input channels may have been zeroed as the layer below's outgoing)
        cols = jnp.broadcast_to(unit, kern.shape)  # the unit's incoming weights: the kernel's last axis
        new[lay.name]["kernel"] = jnp.where(cols, init(k, kern.shape, kern.dtype), kern)
        new[lay.name]["bias"] = jnp.where(unit, 0.0, params[lay.name]["bias"])
        mask[lay.name]["kernel"] = mask[lay.name]["kernel"] | cols
        mask[lay.name]["bias"] = unit
        if lay.norm is not None:
            new[lay.norm]["scale"] = jnp.where(unit, 1.0, params[lay.norm]["scale"])
            new[lay.norm]["bias"] = jnp.where(unit, 0.0, params[lay.norm]["bias"])
            mask[lay.norm] = {"scale": unit, "bias": unit}
        for module, how in lay.out:
            kern_o = new[module]["kernel"]
            m = _outgoing(kern_o, unit, how)
            new[module]["kernel"] = jnp.where(m, 0.0, kern_o)
            mask[module]["kernel"] = mask[module]["kernel"] | m
    return new, mask


def reset_moments(opt_state, mask):
    """``opt_state`` (optax's Adam, alone or chained after clipping) with the first and second
    moments of the entries ``mask`` marks set to 0."""
    if isinstance(opt_state, optax.ScaleByAdamState):
        zero = lambda m, x: jnp.where(m, jnp.zeros_like(x), x)  # noqa: E731
        return opt_state._replace(mu=jax.tree.map(zero, mask, opt_state.mu), nu=jax.tree.map(zero, mask, opt_state.nu))
    if isinstance(opt_state, tuple) and not hasattr(opt_state, "_fields"):  # optax.chain's state
        return tuple(reset_moments(s, mask) for s in opt_state)
    return opt_state


def recycle_lane(net, params, opt_state, grid, inventory, intention, threshold, key):
    """One learner's recycle on a batch: (params, opt_state, units recycled per layer int32 [layers])."""
    dead = dormant(activations(net, params, grid, inventory, intention), threshold)
    new, mask = recycle_params(net, params, dead, key)
    counts = jnp.stack([dead[lay.name].sum() for lay in layers(net)]).astype(jnp.int32)
    return new, reset_moments(opt_state, mask), counts


def transition_batch(replay: RB.Replay, key, batch: int):
    """(grid [B, 10, 10, 16], inventory, intention) of ``batch`` TRANSITION records drawn
    uniformly (the states the learner met; EMPTY records where it has none yet)."""
    start, size = jnp.asarray(replay.start), replay.size
    idx = start[0] + jax.random.randint(key, (batch,), 0, jnp.maximum(size[0], 1))
    recs = jax.tree.map(lambda a: a[idx], replay.records)
    grid = jax.vmap(W.planes)(recs.cells, recs.agent.astype(jnp.int32))
    return grid, recs.inventory, recs.intention


def program(net, batch: int, on_mesh):
    """``recycle(learner, threshold, active) -> (learner, counts int32 [L, layers])``: every active
    lane's dormant units recycled, scored on ``batch`` of its transitions.  The key is derived from
    the lane's key without advancing it, so a run's other draws do not depend on its recycles."""

    def recycle(learner, threshold, active):
        def one(params, opt_state, replay, key, thr):
            k_batch, k_init = jax.random.split(jax.random.fold_in(key, 0x5ED0))
            return recycle_lane(net, params, opt_state, *transition_batch(replay, k_batch, batch), thr, k_init)

        params, opt_state, counts = jax.vmap(one)(learner.params, learner.opt_state, learner.replay, learner.key,
                                                  threshold)
        params = trees.where(active, params, learner.params)
        opt_state = trees.where(active, opt_state, learner.opt_state)
        return learner.replace(params=params, opt_state=opt_state), jnp.where(active[:, None], counts, 0)

    return jax.jit(on_mesh(recycle, 3), donate_argnums=(0,))

