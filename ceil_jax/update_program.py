"""The trainer's update program (SPEC 6): one fused Q-learning plus max-margin step of every
active lane, on a batch drawn from its replay; ``training._build`` compiles it from the parts of
one trainer (``training._Parts``: the config, protocol, network, optimizer, device layout).

With ``Config.idle_lanes='skip'`` (unrolled lanes) each lane's gradient is computed under its own
flag (``trees.cond_or_zeros``), so a lane with no update due costs nothing; the same arithmetic
as the joint gradient (tests/test_idle_lanes.py)."""
from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from . import devices as DV
from . import replay as RB
from . import trees
from .config import Values
from .decisions import N_DECISIONS
from .learner import LOSS_NAMES, Learner, lane_losses_for


def program(c) -> Callable:
    """``update(learner, values, active) -> (learner, loss terms [L, 11])``: one fused update of
    every active lane on a batch drawn from its replay."""
    config, terms, shares, adam, net = c.config, c.proto.algo.terms, c.shares, c.adam, c.net
    net_lanes, planes, local_batch = c.net_lanes, c.planes, c.local_batch
    batch, nl, splits = config.batch_size, c.layout.lanes_per_group, c.layout.batch_splits
    lane_losses = lane_losses_for(terms, config.imitation_loss, config.td_corrected, config.margin_over,
                                  config.margin_push, config.jcom_bound, config.jcom_target)
    # kernels='fast' also leaves out arithmetic whose result no loss term reads, where a batch's
    # kinds sit at known places (fixed batch_shares: transitions, then executions, then outcomes,
    # and no batch split): the target network's forward pass on non-TRANSITION records, and the
    # backward pass of OUTCOME records through the shared layers when the success head is detached.
    known_parts = config.kernels == "fast" and shares is not None and splits == 1
    counts = RB.share_counts(batch, shares) if known_parts else (0, 0, 0)
    n_transition = counts[0]
    n_outcome = counts[2] if config.success_head == "detached" and counts[2] < batch else 0
    nt = n_transition or local_batch  # only TRANSITION records have a TD target
    bootstrap = terms.td and not (config.jcom == "head" and config.jcom_target == "mc")  # 'mc': no bootstrap
    skip = config.idle_lanes == "skip" and config.lane_map == "unroll"

    def update(learner: Learner, values: Values, active):
        keys = jax.vmap(jax.random.split)(learner.key)
        draw = functools.partial(RB.sample, batch=batch, shares=shares, drop_noops=config.exec_noops == "drop")
        full, full_weight = jax.vmap(draw)(learner.replay, keys[:, 1])
        if splits > 1:  # every device of a group draws the whole batch (same key) and takes its slice
            start = jax.lax.axis_index(DV.BATCH) * local_batch
            recs, weight = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, local_batch, axis=1),
                                        (full, full_weight))
        else:
            recs, weight = full, full_weight
        grid = planes(recs.cells, recs.agent.astype(jnp.int32))
        head = lambda x: x[:, :nt]  # noqa: E731
        next_in = (planes(head(recs.next_cells), head(recs.next_agent).astype(jnp.int32)), head(recs.next_inventory),
                   head(recs.next_intention)) if bootstrap else None
        if skip:  # each lane's gradient under its own flag: an idle lane's arithmetic is left out
            lane = lambda x, l: jax.tree.map(lambda a: a[l], x)  # noqa: E731
            outs = [trees.cond_or_zeros(lane_grads, active[l], *(lane(x, l) for x in (
                learner.params, learner.target, grid, recs, weight, values, full if splits > 1 else None, next_in)))
                for l in range(nl)]
            grads, terms_ = (jax.tree.map(lambda *x: jnp.stack(x), *(o[i] for o in outs)) for i in (0, 1))
            return _apply(learner, values, active, grads, terms_, keys)
        if bootstrap:
            q_next, _ = net_lanes(learner.target, *next_in)
            q_next = jnp.pad(jax.lax.stop_gradient(q_next), ((0, 0), (0, local_batch - nt), (0, 0)))
        else:
            q_next = jnp.zeros((nl, local_batch, N_DECISIONS))

        def network(params):
            """Q-values and success logits of the batch; with ``n_outcome`` the OUTCOME records'
            Q-values (which no loss term reads) are cut from the gradient, so that nothing is
            back-propagated through the shared layers for them (their detached success head
            reads the features without training them)."""
            if not n_outcome:
                return net_lanes(params, grid, recs.inventory, recs.intention)
            k = local_batch - n_outcome
            q_a, logit_a = net_lanes(params, grid[:, :k], recs.inventory[:, :k], recs.intention[:, :k])
            q_b, logit_b = net_lanes(params, grid[:, k:], recs.inventory[:, k:], recs.intention[:, k:])
            return jnp.concatenate([q_a, jax.lax.stop_gradient(q_b)], 1), jnp.concatenate([logit_a, logit_b], 1)

        def loss_fn(params):
            q, logit = network(params)
            terms_ = jax.vmap(lane_losses)(q, logit, q_next, recs, weight, values, full if splits > 1 else None)
            return terms_[:, len(LOSS_NAMES) - 1].sum(), terms_  # [L, 11]

        grads, terms_ = jax.grad(loss_fn, has_aux=True)(learner.params)
        return _apply(learner, values, active, grads, terms_, keys)

    def lane_grads(params, target, grid, recs, weight, values, full, next_in):
        """One lane's gradient and loss terms, the same arithmetic as ``update``'s for that lane
        (inputs without the lane axis)."""
        apply = lambda p, *x: net.apply({"params": p}, *x)  # noqa: E731
        if bootstrap:
            q_next = jnp.pad(jax.lax.stop_gradient(apply(target, *next_in)[0]), ((0, local_batch - nt), (0, 0)))
        else:
            q_next = jnp.zeros((local_batch, N_DECISIONS))

        def loss_fn(p):
            if not n_outcome:
                q, logit = apply(p, grid, recs.inventory, recs.intention)
            else:  # as ``update``'s ``network``: no gradient through the OUTCOME records' Q-values
                k = local_batch - n_outcome
                q_a, logit_a = apply(p, grid[:k], recs.inventory[:k], recs.intention[:k])
                q_b, logit_b = apply(p, grid[k:], recs.inventory[k:], recs.intention[k:])
                q, logit = jnp.concatenate([q_a, jax.lax.stop_gradient(q_b)]), jnp.concatenate([logit_a, logit_b])
            # vmapped over a lane axis of 1, as ``update``'s: the terms' reductions compile alike
            one = jax.tree.map(lambda x: x[None], (q, logit, q_next, recs, weight, values, full))
            terms_ = jax.vmap(lane_losses)(*one)[0]
            return terms_[len(LOSS_NAMES) - 1], terms_

        return jax.grad(loss_fn, has_aux=True)(params)

    def _apply(learner, values, active, grads, terms_, keys):
        """Adam's step of every active lane from its gradient (summed over a group's batch slices)."""
        if splits > 1:  # the slices' gradients (and terms) add up to the whole batch's
            grads, terms_ = jax.lax.psum((grads, terms_), DV.BATCH)
        step, opt_state = jax.vmap(adam.update)(grads, learner.opt_state)
        params = jax.tree.map(lambda p, s: p - values.lr.reshape((-1,) + (1,) * (p.ndim - 1)) * s,
                              learner.params, step)
        params = trees.where(active, params, learner.params)
        opt_state = trees.where(active, opt_state, learner.opt_state)
        return learner.replace(params=params, opt_state=opt_state, key=keys[:, 0],
                               updates=learner.updates + active.astype(jnp.int32)), terms_

    return jax.jit(c.on_mesh(update, 3), donate_argnums=(0,))
