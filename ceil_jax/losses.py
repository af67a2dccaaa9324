"""The learner's loss terms (SPEC 6), each a mean over the records it applies to.

Shapes: q, q_next [B, 30]; logit [B]; masks bool [B, 30]; per-record vectors [B]."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .decisions import DO, N_DECISIONS

NEG = -1e9


def masked_mean(x, mask):
    """Mean of x over mask (0 where the mask is empty); masked-out entries, even NaN, are ignored."""
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask.astype(x.dtype)), 1.0)


def td_errors(q, decision, reward, q_next_target, next_legal, terminal, gamma):
    """Squared TD errors [B]: (Q(s,u) - (r + gamma * max_{legal u'} Q_target(s',u')))^2, with the
    bootstrap 0 past the end (terminal) or when the next state has no legal decision."""
    q_sa = jnp.take_along_axis(q, decision[:, None], axis=1)[:, 0]
    has_next = jnp.any(next_legal, axis=1) & ~terminal
    next_max = jnp.max(jnp.where(next_legal, q_next_target, NEG), axis=1)
    target = reward + gamma * jnp.where(has_next, next_max, 0.0)
    return (q_sa - jax.lax.stop_gradient(target)) ** 2


def policy_td_errors(q_com, decision, reward, q_com_next, q_next, next_legal, terminal, gamma, bound=None):
    """Squared TD errors [B] of the communication objective's own values (``Config.jcom='head'``):
    (Q_com(s,u) - (r + gamma * V(s')))^2 with V(s') Q_com's value of what the learner does at s':
    the larger of Q_com(s', [do]) where [do] is in the next legal mask and Q_com(s', u') for u'
    the talking decision the (target) Q picks there; 0 past the end or with no legal decision.
    ``bound`` (``Config.jcom_bound='zero'``: 0.0): V(s') at most this (every reward of the
    communication objective is a cost, so no true value is above 0)."""
    q_sa = jnp.take_along_axis(q_com, decision[:, None], axis=1)[:, 0]
    talk = next_legal & (jnp.arange(N_DECISIONS) != DO)
    say = jnp.argmax(jnp.where(talk, q_next, NEG), axis=1)
    v_say = jnp.where(jnp.any(talk, axis=1), jnp.take_along_axis(q_com_next, say[:, None], axis=1)[:, 0], NEG)
    v_do = jnp.where(next_legal[:, DO], q_com_next[:, DO], NEG)
    has_next = jnp.any(next_legal, axis=1) & ~terminal
    v = jnp.maximum(v_say, v_do)
    if bound is not None:
        v = jnp.minimum(v, bound)
    target = reward + gamma * jnp.where(has_next, v, 0.0)
    return (q_sa - jax.lax.stop_gradient(target)) ** 2


def margins(q, label, legal, lam, accept=None, push_label=True):
    """Max-margin losses [B]: max(0, lam + max_{u in legal, u not in {[do], label}} Q(s,u) - Q(s,label));
    0 where no competitor is legal.  With ``accept`` (bool [B, 30], the decisions the teacher
    accepts at s) the other accepted decisions are no competitors either: the label only has to
    beat the wrong ones (``Config.margin_over='wrong'``).  ``push_label`` False: the same value,
    but its gradient reaches only the competitor (Q(s,label) is held, ``Config.margin_push='down'``),
    so the margin orders the decisions without moving the label's value, which TD alone sets."""
    comp = legal & (jnp.arange(N_DECISIONS) != DO) & (jnp.arange(N_DECISIONS)[None, :] != label[:, None])
    if accept is not None:
        comp = comp & ~accept
    best = jnp.max(jnp.where(comp, q, NEG), axis=1)
    q_label = jnp.take_along_axis(q, label[:, None], axis=1)[:, 0]
    if not push_label:
        q_label = jax.lax.stop_gradient(q_label)
    return jnp.where(jnp.any(comp, axis=1), jax.nn.relu(lam + best - q_label), 0.0)


def bce(logit, target):
    """Binary cross-entropy [B] of a logit against targets in [0, 1]."""
    return jnp.maximum(logit, 0) - logit * target + jnp.log1p(jnp.exp(-jnp.abs(logit)))


def cross_entropy(q, label, legal, accept=None):
    """Softmax cross-entropy [B] of the label over the legal decisions other than [do] (the SPEC 6b
    imitation loss of hil and fil): logsumexp_{u in legal, u != [do]} Q(s,u) - Q(s,label).  With
    ``accept`` the other accepted decisions leave the support (as in ``margins``)."""
    dec = jnp.arange(N_DECISIONS)[None, :]
    others = legal & (dec != DO)
    if accept is not None:
        others = others & ~accept
    support = others | (dec == label[:, None])
    q_label = jnp.take_along_axis(q, label[:, None], axis=1)[:, 0]
    return jax.nn.logsumexp(jnp.where(support, q, NEG), axis=1) - q_label
