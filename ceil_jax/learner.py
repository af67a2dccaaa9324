"""The learner (SPEC 6): its state, its decision rule and its fused loss, for one lane.

``Learner`` is one learner's complete state (a leading lane axis L when batched); ``choose``
turns Q-values into decisions ([do] by the argmax under the classifier's mask, or by the gate;
epsilon-greedy over the legal decisions);
``lane_losses_for`` builds the fused Q-learning plus max-margin loss of one lane's batch for an
algorithm's loss terms.  ``training`` compiles them into the trainer's programs.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from . import losses as L
from . import network as N
from . import protocol as P
from . import replay as RB
from .algorithms import Terms
from .config import Values
from .decisions import DO, NOT_DO

LOSS_NAMES = ("td", "margin", "self_imitation", "success", "total")
# Diagnostics computed with the losses of every update (not trained): the spread of Q over the
# legal decisions (max - min, mean over labelled transitions) and the share of each record kind in
# the batch (EMPTY records, drawn from a kind with nothing stored yet, are in none).
DIAG_NAMES = ("q_spread", "margin_vs_wrong", "batch_transition", "batch_exec", "batch_outcome", "return_gap")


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


class Choice(NamedTuple):
    """What ``choose`` returns for a batch: the decisions taken, the gate (where [do] was
    available: the records' legal masks carry [do] only there) and the greedy decisions (what the
    learner would have taken without exploration; the hindsight labels judge by them)."""

    u: jax.Array  # int32 [B]
    gate: jax.Array  # bool [B]
    greedy: jax.Array  # int32 [B]


def choose(q, logit, legal, values: Values, eps, key, *, rule: str, greedy: bool = False,
           do_explore: str = "take", q_com=None) -> Choice:
    """Decisions from Q-values [B, 30] and success logits [B] over the legal mask [B, 30].

    ``rule`` (config.DO_RULES) says how [do] is decided where it is legal:
    - 'argmax' (SPEC 7c, ceil): the classifier is a mask, [do] joins the argmax of Q where
      sigmoid(logit) >= tau; exploration opens the mask with probability eps_do (``do_explore``
      'take': that draw takes [do]; 'open': it only lets [do] into the argmax);
    - 'gate' (SPEC 6, ahil): [do] is *taken* wherever sigmoid(logit) >= tau, or with
      probability eps_do when exploring; elsewhere the choice excludes it;
    - 'none': [do] is never taken.
    The choice among the other candidates is greedy on Q with epsilon-greedy exploration (``eps``
    [B], uniform over the candidates).  ``greedy``: no exploration at all (test time).
    ``q_com`` [B, 30] (``Config.jcom='head'``, rule 'argmax'): the communication objective's own
    values decide [do] instead of Q's: where the mask lets it in, [do] is taken when Q_com([do])
    is above Q_com of the talking decision Q picks."""
    k_gate, k_rand, k_eps = jax.random.split(key, 3)
    b = q.shape[0]
    can_do = legal[:, DO]
    if rule == "none":
        mask_open = explored = jnp.zeros(b, bool)
    else:
        mask_open = jax.nn.sigmoid(logit) >= values.tau
        explored = jnp.zeros(b, bool) if greedy else jax.random.uniform(k_gate, (b,)) < values.eps_do
    gate = mask_open | explored
    talk = legal & NOT_DO
    if rule == "argmax" and q_com is not None:
        say = jnp.argmax(jnp.where(talk, q, -jnp.inf), axis=-1)
        better = q_com[:, DO] > jnp.take_along_axis(q_com, say[:, None], axis=1)[:, 0]
        greedy_u = jnp.where(mask_open & can_do & better, DO, say)
        cand_do = (gate if do_explore == "open" else mask_open) & can_do
        cand = talk | (jnp.asarray(~NOT_DO) & cand_do[:, None])
    elif rule == "argmax":
        with_do = lambda m: talk | (jnp.asarray(~NOT_DO) & (m & can_do)[:, None])  # noqa: E731
        greedy_u = jnp.argmax(jnp.where(with_do(mask_open), q, -jnp.inf), axis=-1)
        cand = with_do(gate if do_explore == "open" else mask_open)
    else:
        greedy_u = jnp.argmax(jnp.where(talk, q, -jnp.inf), axis=-1)
        if rule == "gate":
            greedy_u = jnp.where(mask_open & can_do, DO, greedy_u)
        cand = talk
    if rule == "argmax" and q_com is not None:
        u = jnp.where(cand_do & better, DO, say)
    else:
        u = jnp.argmax(jnp.where(cand, q, -jnp.inf), axis=-1)
    if not greedy:
        rand = jax.random.categorical(k_rand, jnp.where(cand, 0.0, -jnp.inf), axis=-1)
        u = jnp.where(jax.random.uniform(k_eps, (b,)) < eps, rand, u)
    if rule == "gate":
        u = jnp.where(gate & can_do, DO, u)
    elif rule == "argmax" and do_explore == "take":
        u = jnp.where(explored & can_do, DO, u)
    return Choice(u.astype(jnp.int32), gate, greedy_u.astype(jnp.int32))


def _masks(r, td_corrected: bool, mc: bool) -> dict:
    """The record masks [B] the loss terms average over: each kind, the labelled transitions, the
    transitions whose episode return is known, TD's (without corrected decisions unless
    ``td_corrected``; with ``mc`` only those whose return is known) and the spread's."""
    kind = r.kind
    is_t, is_x, is_o = kind == RB.TRANSITION, kind == RB.EXEC, kind == RB.OUTCOME
    labelled = is_t & r.has_label
    td = is_t if td_corrected else is_t & ~r.corrected
    known = is_t & ~jnp.isnan(r.ret)
    return dict(t=is_t, x=is_x, o=is_o, labelled=labelled, known=known,
                td=td & known if mc else td,
                spread=labelled & jnp.any(r.legal & NOT_DO, 1))


def _td_errors(q, q_com, q_next, q_com_next, recs, v: Values, mc: bool, jcom_bound: str):
    """J_com's per-record squared error [B]: with a head (``q_com``) and ``mc``, Q_com against the
    return its episode paid; with a head, Q_com's TD error bootstrapped on what Q would do next
    (``jcom_bound`` 'zero': that bootstrap at most 0); without one, Q's TD error."""
    if q_com is not None and mc:
        q_sa = jnp.take_along_axis(q_com, recs.decision[:, None], axis=1)[:, 0]
        return (q_sa - jnp.nan_to_num(recs.ret)) ** 2
    if q_com is not None:
        return L.policy_td_errors(q_com, recs.decision, recs.reward, q_com_next, q_next, recs.next_legal,
                                  recs.terminal, v.gamma, 0.0 if jcom_bound == "zero" else None)
    return L.td_errors(q, recs.decision, recs.reward, q_next, recs.next_legal, recs.terminal, v.gamma)


def lane_losses_for(terms: Terms, imitation_loss: str = "margin", td_corrected: bool = True,
                    margin_over: str = "all", margin_push: str = "both", jcom_bound: str = "none",
                    jcom_target: str = "td"):
    """The fused loss of one lane's batch for an algorithm's ``terms``:
    ``(q [B,30], logit [B], q_next_target [B,30], records, self-imitation weight [B], values,
    full=None) -> [td, margin, self_imitation, success, total, *DIAG_NAMES]``; every term is a mean
    over the records it applies to (TRANSITION for TD, without corrected decisions unless
    ``td_corrected``; labelled TRANSITION for the imitation term, the margin or with
    ``imitation_loss='ce'`` softmax cross-entropy, against every other legal decision or with
    ``margin_over='wrong'`` only against those the teacher would not accept; EXEC, weighted by its
    execution's score, for self-imitation; OUTCOME for the success head).
    total = td_weight * td + margin + si_weight * self_imitation + success_weight * success.
    ``q`` and ``q_next`` may carry Q_com beside Q (``network.split_q``, ``Config.jcom='head'``):
    then TD trains Q_com alone (``losses.policy_td_errors``; ``jcom_bound`` 'zero': its
    bootstrap at most 0; ``jcom_target`` 'mc': regressed on the return its episode paid from the
    decision on, ``records.ret``, over the TD records whose return is known) and the other terms Q.
    ``margin_push`` 'down': the margin and self-imitation terms push only the competitors down
    (the label's Q-value held), so TD alone sets the labels' values (``losses.margins``).
    Diagnostics: the spread of Q over the legal decisions, the margin against wrong decisions only
    (whichever margin is trained; its gap to the full margin is the part owed to other correct
    decisions), the batch share of each record kind, and ``return_gap``: the mean of the value
    that J_com's decisions read (Q_com with a head, else Q) at the decision taken, minus the
    return its episode paid from there (TRANSITION records whose episode has ended; positive:
    the teacher's remaining effort under-rated).

    ``full``: the whole batch when ``records`` is one device's slice of it (``devices.Layout``'s
    batch splits): every mean then divides this slice's sum by the whole batch's count, so the
    slices' terms (and gradients) add up to the whole batch's."""

    push = margin_push == "both"
    mc = jcom_target == "mc"

    def lane_losses(q, logit, q_next, recs, weight, v: Values, full=None):
        """Loss terms [5] and diagnostics [5] of one lane's batch (or of its slice)."""

        m = _masks(recs, td_corrected, mc)
        mf = m if full is None else _masks(full, td_corrected, mc)
        n_full = mf["t"].shape[0]

        def mean(x, k):  # this slice's sum over mask k / the whole batch's count of k
            return jnp.sum(jnp.where(m[k], x, 0.0)) / jnp.maximum(jnp.sum(mf[k].astype(jnp.float32)), 1.0)

        zero = jnp.float32(0)
        q, q_com = N.split_q(q)
        q_next, q_com_next = N.split_q(q_next)
        td = mean(_td_errors(q, q_com, q_next, q_com_next, recs, v, mc, jcom_bound), "td") if terms.td else zero
        accept = recs.accept if margin_over == "wrong" else None
        if not terms.margin:
            margin = zero
        elif imitation_loss == "ce":
            margin = mean(L.cross_entropy(q, recs.label, recs.legal, accept), "labelled")
        else:
            margin = mean(L.margins(q, recs.label, recs.legal, v.margin, accept, push), "labelled")
        vs_wrong = mean(L.margins(q, recs.label, recs.legal, v.margin, recs.accept), "labelled")
        if terms.self_imitation:
            si = mean(weight * L.margins(q, recs.decision, recs.legal, v.margin, push_label=push), "x")
        else:
            si = zero
        succ = mean(L.bce(logit, recs.score), "o") if terms.success else zero
        no_do = recs.legal & NOT_DO
        spread = jnp.max(jnp.where(no_do, q, L.NEG), 1) - jnp.min(jnp.where(no_do, q, -L.NEG), 1)
        share = lambda k: jnp.sum(m[k].astype(jnp.float32)) / n_full  # noqa: E731
        valued = jnp.take_along_axis(q if q_com is None else q_com, recs.decision[:, None], axis=1)[:, 0]
        gap = mean(valued - jnp.nan_to_num(recs.ret), "known")
        total = v.td_weight * td + margin + v.si_weight * si + v.success_weight * succ
        return jnp.stack([td, margin, si, succ, total, mean(spread, "spread"), vs_wrong, share("t"), share("x"),
                          share("o"), gap])

    return lane_losses
