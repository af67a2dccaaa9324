"""On-device replay (SPEC 6, 6b): fixed-size records holding compact states, one ring per record
kind (three segments of one buffer), and a small ring of execution outcomes looked up by
execution id at sampling time.

Record kinds: TRANSITION (TD on costs, margin on instructive labels), EXEC (a decision inside an
execution: self-imitation weighted by its execution's score), OUTCOME (state and intention at
[do] with the execution's score: the success head).  Planes are rebuilt inside the update.

A batch is drawn either uniformly over every stored record or with fixed shares per kind
(SPEC 6b batch composition), so that the success head and self-imitation see data every update.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from . import rules as R
from . import world as W
from .decisions import DO, N_DECISIONS, PRIM0
from .records import Emission

EMPTY, TRANSITION, EXEC, OUTCOME = 0, 1, 2, 3


@struct.dataclass
class Records:
    """Fields of records, each with a leading record axis."""

    kind: jax.Array  # uint8
    cells: jax.Array  # uint8 [10, 10]
    agent: jax.Array  # uint8 [2]
    inventory: jax.Array  # uint8 [19]
    intention: jax.Array  # int32
    legal: jax.Array  # bool [30]
    decision: jax.Array  # int32
    reward: jax.Array  # float32
    label: jax.Array  # int32
    has_label: jax.Array  # bool
    next_cells: jax.Array
    next_agent: jax.Array
    next_inventory: jax.Array
    next_intention: jax.Array
    next_legal: jax.Array
    terminal: jax.Array  # bool
    corrected: jax.Array  # bool (TRANSITION: the teacher's answer was applied instead)
    exec_id: jax.Array  # int32 (EXEC)
    score: jax.Array  # float32 (OUTCOME)
    accept: jax.Array  # bool [30] (TRANSITION with a label: the decisions the teacher accepts as correct)
    episode_id: jax.Array  # int32 (TRANSITION: its episode, -1 none)
    return_before: jax.Array  # float32 (TRANSITION: its episode's discounted return before it)
    discount: jax.Array  # float32 (TRANSITION: gamma^t, t the transitions before it in its episode)
    ret: jax.Array  # float32 (TRANSITION, filled in by ``sample``: the discounted return from it to its
    #                 episode's end, ``returns``; NaN while the episode runs or once forgotten; 0 as stored)


KINDS = (TRANSITION, EXEC, OUTCOME)


@struct.dataclass
class Replay:
    """Records [capacity] in three segments, one ring per kind (TRANSITION, EXEC, OUTCOME):
    segment k holds slots start[k] .. start[k] + seg[k] - 1."""

    records: Records  # [capacity]
    pos: jax.Array  # int32 [3] next write slot of each kind, within its segment
    size: jax.Array  # int32 [3] filled records of each kind
    outcome_id: jax.Array  # int32 [outcomes] execution id held in each slot (-1 none)
    outcome_score: jax.Array  # float32 [outcomes]
    episode_id: jax.Array  # int32 [episodes] id of the ended episode held in each slot (-1 none)
    episode_return: jax.Array  # float32 [episodes] its discounted return, sum_t gamma^t r_t over its transitions
    seg: tuple = struct.field(pytree_node=False, default=(1, 1, 1))  # capacities of the segments

    @property
    def start(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.seg)[:2]]).astype(np.int32)


def total(replay: Replay):
    """Records held, all kinds together (int32; [L] for a batch of replays)."""
    return replay.size.sum(-1)


def _zeros(n):
    z = lambda shape, dt: jnp.zeros((n,) + shape, dt)  # noqa: E731
    return Records(kind=z((), jnp.uint8), cells=z((R.SIZE, R.SIZE), jnp.uint8), agent=z((2,), jnp.uint8),
                   inventory=z((R.N_ITEMS,), jnp.uint8), intention=z((), jnp.int32),
                   legal=z((N_DECISIONS,), bool), decision=z((), jnp.int32), reward=z((), jnp.float32),
                   label=z((), jnp.int32), has_label=z((), bool), next_cells=z((R.SIZE, R.SIZE), jnp.uint8),
                   next_agent=z((2,), jnp.uint8), next_inventory=z((R.N_ITEMS,), jnp.uint8),
                   next_intention=z((), jnp.int32), next_legal=z((N_DECISIONS,), bool), terminal=z((), bool),
                   corrected=z((), bool), exec_id=z((), jnp.int32), score=z((), jnp.float32),
                   accept=z((N_DECISIONS,), bool), episode_id=z((), jnp.int32) - 1, return_before=z((), jnp.float32),
                   discount=z((), jnp.float32), ret=z((), jnp.float32))


def init(capacity: int | tuple[int, int, int], outcomes: int | None = None) -> Replay:
    """An empty replay: ``capacity`` is the records of each kind (transition, exec, outcome), or
    one number for a transition-only replay (the other kinds get one slot each); ``outcomes``
    outcome slots (default: the total capacity).  The ended episodes' returns get as many slots
    as the transition ring (every episode writes at least one transition, so an episode whose
    transitions are still held is never pushed out of it by later ones)."""
    seg = (int(capacity), 1, 1) if np.ndim(capacity) == 0 else tuple(int(c) for c in capacity)
    if len(seg) != 3 or min(seg) < 1:
        raise ValueError(f"replay capacity needs three positive segment sizes, got {capacity!r}")
    outcomes = outcomes or sum(seg)
    return Replay(records=_zeros(sum(seg)), pos=jnp.zeros(3, jnp.int32), size=jnp.zeros(3, jnp.int32),
                  outcome_id=jnp.full(outcomes, -1, jnp.int32), outcome_score=jnp.zeros(outcomes, jnp.float32),
                  episode_id=jnp.full(seg[0], -1, jnp.int32), episode_return=jnp.zeros(seg[0], jnp.float32), seg=seg)


def bytes_per_record() -> int:
    r = jax.eval_shape(lambda: _zeros(1))
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(r)))


def nbytes(capacity: int, outcomes: int | None = None, episodes: int | None = None) -> int:
    """Device memory of a replay (records plus outcome ring plus the ended episodes' returns,
    ``episodes`` slots, default ``capacity``)."""
    return capacity * bytes_per_record() + 8 * (outcomes or capacity) + 8 * (episodes or capacity)


def from_emission(em: Emission, hindsight: bool = False) -> Records:
    """The record kinds of an Emission batch (any leading shape) as one flat Records:
    transitions, exec records, outcomes and, with ``hindsight``, the hindsight labels (SPEC 7c) as
    OUTCOME records too (their exec_id -1: no execution's weight)."""
    lead = em.levels.ndim - 1
    t, x, o = em.transition, em.exec, em.outcome
    flat = lambda a: a.reshape((-1,) + a.shape[lead:])  # noqa: E731
    t, x, o = jax.tree.map(flat, t), jax.tree.map(flat, x), jax.tree.map(flat, o)
    n = t.valid.shape[0]
    i32, f32 = jnp.zeros(n, jnp.int32), jnp.zeros(n, jnp.float32)
    fls, nolegal = jnp.zeros(n, bool), jnp.zeros((n, N_DECISIONS), bool)
    snap = lambda s: (s.cells, s.agent.astype(jnp.uint8), s.inventory)  # noqa: E731
    tc, ta, ti = snap(t.obs)
    nc, na, ni = snap(t.next_obs)
    xc, xa, xi = snap(x.obs)
    oc, oa, oi = snap(o.obs)
    kind = lambda valid, k: jnp.where(valid, k, EMPTY).astype(jnp.uint8)  # noqa: E731
    trans = Records(kind(t.valid, TRANSITION), tc, ta, ti, t.intention, t.legal, t.decision, t.reward, t.label,
                    t.has_label, nc, na, ni, t.next_intention, t.next_legal, t.terminal, t.corrected, i32, f32,
                    t.accept, t.episode_id, t.return_before, t.discount, f32)
    execs = Records(kind(x.valid, EXEC), xc, xa, xi, x.intention, x.legal, x.decision, f32, i32, fls,
                    xc, xa, xi, x.intention, nolegal, fls, fls, x.exec_id, f32, nolegal, i32 - 1, f32, f32, f32)
    outs = Records(kind(o.valid, OUTCOME), oc, oa, oi, o.intention, nolegal, i32 + DO, f32, i32, fls,
                   oc, oa, oi, o.intention, nolegal, fls, fls, o.exec_id, o.score, nolegal, i32 - 1, f32, f32, f32)
    parts = [trans, execs, outs]
    if hindsight:
        h = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[lead + 1:]), em.hindsight)  # [n * 8]
        m = h.valid.shape[0]
        hi32, hf32 = jnp.zeros(m, jnp.int32), jnp.zeros(m, jnp.float32)
        hfls, hno = jnp.zeros(m, bool), jnp.zeros((m, N_DECISIONS), bool)
        hc, ha, hinv = snap(h.obs)
        parts.append(Records(kind(h.valid, OUTCOME), hc, ha, hinv, h.intention, hno, hi32 + DO, hf32, hi32, hfls,
                             hc, ha, hinv, h.intention, hno, hfls, hfls, hi32 - 1, h.label, hno, hi32 - 1, hf32, hf32,
                             hf32))
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)


def insert(replay: Replay, recs: Records, outcome_ids=None, outcome_scores=None, outcome_valid=None) -> Replay:
    """Write the non-empty ``recs`` into the ring of their kind (in order, wrapping), the given
    outcomes into the outcome ring (slot = id mod size), and the return of every episode whose
    last transition is among ``recs`` (a terminal TRANSITION: return_before + discount * reward)
    into the episode ring (slot = id mod size)."""
    total_cap = replay.records.kind.shape[0]
    slot = jnp.full(recs.kind.shape, total_cap, jnp.int32)  # total_cap: out of bounds, dropped
    pos, size = [], []
    for k, kind in enumerate(KINDS):
        cap, start = replay.seg[k], int(replay.start[k])
        valid = recs.kind == kind
        offset = jnp.cumsum(valid.astype(jnp.int32)) - 1
        n = jnp.sum(valid.astype(jnp.int32))
        # A batch larger than the ring keeps its newest ``cap`` records.
        keep = valid & (offset >= n - cap)
        slot = jnp.where(keep, start + (replay.pos[k] + offset) % cap, slot)
        pos.append((replay.pos[k] + n) % cap)
        size.append(jnp.minimum(replay.size[k] + n, cap))
    records = jax.tree.map(lambda buf, new: buf.at[slot].set(new, mode="drop"), replay.records, recs)
    out_id, out_score = replay.outcome_id, replay.outcome_score
    if outcome_ids is not None:
        m = out_id.shape[0]
        oslot = jnp.where(outcome_valid, outcome_ids % m, m)
        out_id = out_id.at[oslot].set(outcome_ids, mode="drop")
        out_score = out_score.at[oslot].set(outcome_scores, mode="drop")
    e = replay.episode_id.shape[0]
    ended = (recs.kind == TRANSITION) & recs.terminal & (recs.episode_id >= 0)
    eslot = jnp.where(ended, recs.episode_id % e, e)
    ep_id = replay.episode_id.at[eslot].set(recs.episode_id, mode="drop")
    ep_return = replay.episode_return.at[eslot].set(recs.return_before + recs.discount * recs.reward, mode="drop")
    return replay.replace(records=records, pos=jnp.stack(pos), size=jnp.stack(size), outcome_id=out_id,
                          outcome_score=out_score, episode_id=ep_id, episode_return=ep_return)


def insert_emission(replay: Replay, em: Emission, hindsight: bool = False) -> Replay:
    """Insert an Emission batch's records (``from_emission``) and its ended executions' scores."""
    o = em.outcome
    return insert(replay, from_emission(em, hindsight), o.exec_id.reshape(-1), o.score.reshape(-1),
                  o.valid.reshape(-1))


def exec_weight(replay: Replay, exec_id):
    """Score of execution ``exec_id`` once it has ended, 0 while pending (or forgotten)."""
    m = replay.outcome_id.shape[0]
    slot = exec_id % m
    return jnp.where((replay.outcome_id[slot] == exec_id) & (exec_id >= 0), replay.outcome_score[slot], 0.0)


def returns(replay: Replay, recs: Records):
    """float32 [...] (the records' leading shape): for each TRANSITION record whose episode has
    ended and is still held in the episode ring, the discounted return from its decision to the
    episode's end, sum_{k>=t} gamma^(k-t) r_k = (episode return - return_before) / gamma^t (for
    ceil's costs: minus the cost the teacher was paid from this decision on); NaN elsewhere (and
    where gamma^t has underflowed to 0).  In float32 its error is about 1e-7 |return| / gamma^t:
    below 1e-3 for the ~800 decisions of bake_pork's cap at gamma 0.99."""
    e = replay.episode_id.shape[0]
    slot = jnp.where(recs.episode_id >= 0, recs.episode_id, 0) % e
    known = ((recs.kind == TRANSITION) & (recs.episode_id >= 0) & (replay.episode_id[slot] == recs.episode_id)
             & (recs.discount > 0))
    ret = (replay.episode_return[slot] - recs.return_before) / jnp.where(known, recs.discount, 1.0)
    return jnp.where(known, ret, jnp.nan)


def changes_nothing(recs: Records):
    """bool [...] (the records' leading shape): EXEC records whose decision is a primitive that
    ``world.step`` maps to the same cells, agent and inventory (a move into block or water; an
    interaction that does nothing there: nothing to pick up, no such recipe, or needs unmet);
    ``Config.exec_noops='drop'`` gives them weight 0."""
    lead = recs.kind.shape
    flat = lambda a: a.reshape((-1,) + a.shape[len(lead):])  # noqa: E731
    cells, agent = flat(recs.cells), flat(recs.agent).astype(jnp.int32)
    inv, dec = flat(recs.inventory), flat(recs.decision)
    prim = (dec >= PRIM0) & (dec < DO)

    def same(c, a, i, act):
        s = W.WorldState(c, a, i, jnp.int32(0), jnp.int32(0))
        t = W.step(s, act)
        return jnp.all(t.cells == c) & jnp.all(t.agent == a) & jnp.all(t.inventory == i)

    unchanged = jax.vmap(same)(cells, agent, inv, jnp.where(prim, dec - PRIM0, 0))
    return ((flat(recs.kind) == EXEC) & prim & unchanged).reshape(lead)


def share_counts(batch: int, shares) -> tuple[int, int, int]:
    """Records of each kind in a batch of ``batch`` with fixed ``shares`` (rounded; the remainder
    goes to the kind with the largest share)."""
    n = [int(round(batch * s)) for s in shares]
    n[int(np.argmax(shares))] += batch - sum(n)
    return tuple(n)


def sample(replay: Replay, key, batch: int, shares=None, drop_noops: bool = False):
    """``batch`` records (their ``ret`` filled in, ``returns``) and their self-imitation weights.
    ``shares`` None: uniform over every
    stored record; else fixed (transition, exec, outcome) fractions, each part uniform over its
    kind (a kind with no records yet gives EMPTY records, which every loss term ignores).
    ``drop_noops``: EXEC records that change nothing (``changes_nothing``) get weight 0."""
    start = jnp.asarray(replay.start)
    if shares is None:
        g = jax.random.randint(key, (batch,), 0, jnp.maximum(total(replay), 1))
        ends = jnp.cumsum(replay.size)
        k = jnp.sum(g[:, None] >= ends[None, :], axis=1).clip(0, 2)
        idx = start[k] + g - (ends - replay.size)[k]
    else:
        parts = []
        for k, (n, key_k) in enumerate(zip(share_counts(batch, shares), jax.random.split(key, 3))):
            if n:
                parts.append(start[k] + jax.random.randint(key_k, (n,), 0, jnp.maximum(replay.size[k], 1)))
        idx = jnp.concatenate(parts)
    recs = jax.tree.map(lambda a: a[idx], replay.records)
    recs = recs.replace(ret=returns(replay, recs))
    weight = exec_weight(replay, recs.exec_id)
    return recs, jnp.where(changes_nothing(recs), 0.0, weight) if drop_noops else weight
