"""The learner (SPEC 6): its state, its decision rule and its fused loss, for one lane.

``Learner`` is one learner's complete state (a leading lane axis L when batched); ``choose``
turns Q-values into decisions (the [do] gate, epsilon-greedy over the legal decisions);
``lane_losses_for`` builds the fused Q-learning plus max-margin loss of one lane's batch for an
algorithm's loss terms.  ``training`` compiles them into the trainer's programs.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from . import losses as L
from . import protocol as P
from . import replay as RB
from .algorithms import Terms
from .config import Values
from .decisions import DO, NOT_DO

LOSS_NAMES = ("td", "margin", "self_imitation", "success", "total")
# Diagnostics computed with the losses of every update (not trained): the spread of Q over the
# legal decisions (max - min, mean over labelled transitions) and the share of each record kind in
# the batch (EMPTY records, drawn from a kind with nothing stored yet, are in none).
DIAG_NAMES = ("q_spread", "margin_vs_wrong", "batch_transition", "batch_exec", "batch_outcome")


@struct.dataclass
class Learner:
    """One learner's complete state (leading lane axis L when batched)."""

    params: Any
    target: Any
    opt_state: Any
    proto: P.ProtocolState
    replay: RB.Replay
    key: jax.Array
    updates: jax.Array  # int32


def choose(q, logit, legal, values: Values, eps, key, *, gated: bool, greedy: bool = False):
    """Decisions [B] from Q-values [B, 30] over the legal mask [B, 30] (SPEC 6): for gated
    algorithms [do] is *taken* wherever it is legal and the gate opens (sigmoid(logit) >= tau, or
    with probability eps_do when exploring); otherwise the choice excludes [do] and is greedy on
    Q with epsilon-greedy exploration (``eps`` [B]).  Returns (u int32 [B], gate bool [B])."""
    k_gate, k_rand, k_eps = jax.random.split(key, 3)
    b = q.shape[0]
    if gated:
        gate = jax.nn.sigmoid(logit) >= values.tau
        if not greedy:
            gate = gate | (jax.random.uniform(k_gate, (b,)) < values.eps_do)
    else:
        gate = jnp.zeros(b, bool)
    mask = legal & NOT_DO
    u = jnp.argmax(jnp.where(mask, q, -jnp.inf), axis=-1)
    if not greedy:
        rand = jax.random.categorical(k_rand, jnp.where(mask, 0.0, -jnp.inf), axis=-1)
        u = jnp.where(jax.random.uniform(k_eps, (b,)) < eps, rand, u)
    u = jnp.where(gate & legal[:, DO], DO, u)
    return u.astype(jnp.int32), gate


def lane_losses_for(terms: Terms, imitation_loss: str = "margin", td_corrected: bool = True,
                    margin_over: str = "all"):
    """The fused loss of one lane's batch for an algorithm's ``terms``:
    ``(q [B,30], logit [B], q_next_target [B,30], records, self-imitation weight [B], values,
    full=None) -> [td, margin, self_imitation, success, total, *DIAG_NAMES]``; every term is a mean
    over the records it applies to (TRANSITION for TD, without corrected decisions unless
    ``td_corrected``; labelled TRANSITION for the imitation term, the margin or with
    ``imitation_loss='ce'`` softmax cross-entropy, against every other legal decision or with
    ``margin_over='wrong'`` only against those the teacher would not accept; EXEC, weighted by its
    execution's score, for self-imitation; OUTCOME for the success head).
    total = td_weight * td + margin + si_weight * self_imitation + success_weight * success.
    Diagnostics: the spread of Q over the legal decisions, the margin against wrong decisions only
    (whichever margin is trained; its gap to the full margin is the part owed to other correct
    decisions), and the batch share of each record kind.

    ``full``: the whole batch when ``records`` is one device's slice of it (``devices.Layout``'s
    batch splits): every mean then divides this slice's sum by the whole batch's count, so the
    slices' terms (and gradients) add up to the whole batch's."""

    def lane_losses(q, logit, q_next, recs, weight, v: Values, full=None):
        """Loss terms [5] and diagnostics [5] of one lane's batch (or of its slice)."""

        def masks(r):
            kind = r.kind
            is_t, is_x, is_o = kind == RB.TRANSITION, kind == RB.EXEC, kind == RB.OUTCOME
            labelled = is_t & r.has_label
            return dict(t=is_t, x=is_x, o=is_o, labelled=labelled,
                        td=is_t if td_corrected else is_t & ~r.corrected,
                        spread=labelled & jnp.any(r.legal & NOT_DO, 1))

        m = masks(recs)
        mf = m if full is None else masks(full)
        n_full = mf["t"].shape[0]

        def mean(x, k):  # this slice's sum over mask k / the whole batch's count of k
            return jnp.sum(jnp.where(m[k], x, 0.0)) / jnp.maximum(jnp.sum(mf[k].astype(jnp.float32)), 1.0)

        zero = jnp.float32(0)
        td = mean(L.td_errors(q, recs.decision, recs.reward, q_next, recs.next_legal, recs.terminal, v.gamma),
                  "td") if terms.td else zero
        accept = recs.accept if margin_over == "wrong" else None
        if not terms.margin:
            margin = zero
        elif imitation_loss == "ce":
            margin = mean(L.cross_entropy(q, recs.label, recs.legal, accept), "labelled")
        else:
            margin = mean(L.margins(q, recs.label, recs.legal, v.margin, accept), "labelled")
        vs_wrong = mean(L.margins(q, recs.label, recs.legal, v.margin, recs.accept), "labelled")
        if terms.self_imitation:
            si = mean(weight * L.margins(q, recs.decision, recs.legal, v.margin), "x")
        else:
            si = zero
        succ = mean(L.bce(logit, recs.score), "o") if terms.success else zero
        no_do = recs.legal & NOT_DO
        spread = jnp.max(jnp.where(no_do, q, L.NEG), 1) - jnp.min(jnp.where(no_do, q, -L.NEG), 1)
        share = lambda k: jnp.sum(m[k].astype(jnp.float32)) / n_full  # noqa: E731
        total = v.td_weight * td + margin + v.si_weight * si + v.success_weight * succ
        return jnp.stack([td, margin, si, succ, total, mean(spread, "spread"), vs_wrong, share("t"), share("x"),
                          share("o")])

    return lane_losses
