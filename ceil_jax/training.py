"""The learner and trainer (SPEC 6): one learner configured per algorithm, trained end to end.

``make_train(config)`` builds pure jitted pieces over a leading *lane* axis L (one lane = one
independent learner: a seed, or a seed x swept-values pair):

  init(keys [L]) -> Learner [L]
  act(learner, values, eps_frl, beta, active) -> (learner, stats) a chunk of micro-steps (scan,
        forward passes only) for every world of every lane, inserted into the replay
  update(learner, values, active) -> (learner, losses)           one fused update per lane

A Python driver (``Run``) calls them between progress reports, evaluations and checkpoints: on
XLA:CPU a convolution's backward pass inside ``lax.scan`` ran 13-20x slower than the same update
called from Python (measured on the pinned JAX, see README), so updates are never scanned.
The network's convolutions are unrolled per lane (``Config.lane_map='unroll'``): vmapping them
over per-lane weights ran 2-3x slower.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from . import conversation as CV
from . import devices as DV
from . import evaluation as EV
from . import heldout as HO
from . import losses as L
from . import network as N
from . import protocol as P
from . import replay as RB
from . import tasks as T
from . import trees
from . import world as W
from .algorithms import Terms
from .config import Config, Values
from .decisions import DO, N_DECISIONS, NOT_DO


LOSS_NAMES = ("td", "margin", "self_imitation", "success", "total")
# Diagnostics computed with the losses of every update (not trained): the spread of Q over the
# legal decisions (max - min, mean over labelled transitions) and the share of each record kind in
# the batch (EMPTY records, drawn from a kind with nothing stored yet, are in none).
DIAG_NAMES = ("q_spread", "margin_vs_wrong", "batch_transition", "batch_exec", "batch_outcome")
STAT_NAMES = ("episodes", "successes", "episode_requests", "episode_cost", "episode_steps", "requests",
              "instructive", "evaluative", "micro_steps", "accepted")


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


class Trainer(NamedTuple):
    config: Config  # the program part of the configuration (driver-only fields at defaults)
    proto: P.Protocol
    terms: Terms
    lanes: int
    init: Callable
    act: Callable
    update: Callable
    sync_target: Callable
    evaluate: Callable  # (learner, values, lane) -> (success rate, success [n])
    heldout: Callable  # (learner, lane) -> (navigation accuracy, other accuracy) on expert-labelled states
    layout: DV.Layout  # the devices the lanes live on
    place: Callable  # a learner (e.g. restored from a checkpoint) laid out on them


# Fields that only steer the Python driver; they never change a compiled program.
DRIVER_FIELDS = ("budget", "seeds", "replay_ratio", "learning_starts", "target_every", "eval_every",
                 "frl_eps_start", "frl_eps_end", "frl_eps_fraction", "beta", "beta_end", "beta_decay", "update_unit")


def program_config(config: Config) -> Config:
    defaults = Config()
    return config.replace(**{f: getattr(defaults, f) for f in DRIVER_FIELDS})


def make_train(config: Config, lanes: int | None = None) -> Trainer:
    """The jitted pieces of ``config`` for ``lanes`` learners (default ``config.seeds``).
    Built once per process for each program (configurations differing only in DRIVER_FIELDS
    share it)."""
    return _build(program_config(config), lanes or config.seeds)


# The Config fields that test-time evaluation and the held-out accuracy depend on: the protocol's
# (heldout.PROTOCOL_FIELDS), the network's (network.for_config) and the evaluation sets'.
EVAL_FIELDS = HO.PROTOCOL_FIELDS + ("kernel_init", "intention_input", "norm", "success_head", "kernels", "eval_layouts",
                                    "eval_seed", "heldout_states")


def evaluation_config(config: Config) -> Config:
    """``config`` reduced to EVAL_FIELDS (the others at their defaults): trainers whose
    configurations agree there share one compiled evaluator."""
    return Config(**{f: getattr(config, f) for f in EVAL_FIELDS})


@functools.lru_cache(maxsize=16)
def _evaluation(config: Config):
    """Test-time evaluation and held-out accuracy of one lane's parameters, compiled once per
    process for each ``evaluation_config``: ``evaluate(params, values, known) ->
    evaluation.Evaluation`` over the eval layouts and ``heldout(params) -> (navigation accuracy,
    other accuracy)``."""
    proto = P.make(config)
    algo = proto.algo
    net = N.for_config(config)

    def greedy_policy(pv, key, conv, legal):
        params, values = pv
        q, logit = net.apply({"params": params}, jax.vmap(W.planes)(conv.world.cells, conv.world.agent),
                             conv.world.inventory, CV.intention(conv))
        return choose(q, logit, legal, values, jnp.zeros(q.shape[0]), key, gated=algo.gated, greedy=True)

    evaluator = EV.make_evaluator(proto, greedy_policy, config.eval_layouts)
    eval_keys = EV.eval_keys(config.eval_seed, config.eval_layouts)

    def evaluate(params, values: Values, known) -> EV.Evaluation:
        return evaluator((params, values), known, eval_keys, jax.random.PRNGKey(config.eval_seed))

    heldout_set = []  # built on first use: (cells, agent, inventory, intention, legal, correct, nav)

    @jax.jit
    def heldout_accuracy(params, cells, agent, inventory, intention, legal, correct, nav):
        q, _ = net.apply({"params": params}, jax.vmap(W.planes)(cells, agent), inventory, intention)
        choice = jnp.argmax(jnp.where(legal & NOT_DO, q, -jnp.inf), axis=-1)
        hit = jnp.take_along_axis(correct, choice[:, None], axis=1)[:, 0]
        return L.masked_mean(hit.astype(jnp.float32), nav), L.masked_mean(hit.astype(jnp.float32), ~nav)

    def heldout(params):
        if not heldout_set:
            heldout_set.extend(HO.expert_states(proto, config.heldout_states, config.eval_seed))
        return tuple(float(x) for x in heldout_accuracy(params, *heldout_set))

    return evaluate, heldout


@functools.lru_cache(maxsize=16)
def _build(config: Config, lanes: int) -> Trainer:
    proto = P.make(config)
    algo = proto.algo
    terms = algo.terms
    net = N.for_config(config)
    adam = optax.scale_by_adam()
    if config.grad_clip > 0:  # per learner: the update is vmapped over lanes
        adam = optax.chain(optax.clip_by_global_norm(config.grad_clip), adam)
    shares = None if config.batch_shares == "uniform" else config.batch_shares
    n_worlds, chunk, batch = config.n_worlds, config.chunk, config.batch_size
    vmap_lanes = config.lane_map == "vmap"
    layout = DV.Layout(lanes, batch, config.devices)
    nl = layout.lanes_per_group  # lanes inside one device's program
    splits = layout.batch_splits
    local_batch = batch // splits

    def net_lanes(params, grid, inventory, intention):
        """The network for every lane: params [L, ...], inputs [L, B, ...]."""
        if vmap_lanes:
            return jax.vmap(lambda p, g, i, t: net.apply({"params": p}, g, i, t))(params, grid, inventory, intention)
        outs = [net.apply({"params": jax.tree.map(lambda x: x[l], params)}, grid[l], inventory[l], intention[l])
                for l in range(grid.shape[0])]
        return jnp.stack([o[0] for o in outs]), jnp.stack([o[1] for o in outs])

    planes = jax.vmap(jax.vmap(W.planes))  # [L, B, 10, 10] cells, [L, B, 2] agent -> [L, B, 10, 10, 16]

    def init_one(key):
        k_net, k_proto, k_run = jax.random.split(key, 3)
        params = net.init(k_net, *N.dummy_inputs())["params"]
        return Learner(params=params, target=params, opt_state=adam.init(params), proto=proto.init(k_proto),
                       replay=RB.init(config.replay_segments), key=k_run, updates=jnp.int32(0))

    @functools.partial(jax.jit, out_shardings=layout.lane_sharding if layout.devices > 1 else None)
    def init(keys):
        learner = jax.vmap(init_one)(keys)
        return learner.replace(target=jax.tree.map(jnp.copy, learner.params))

    def on_mesh(fn, n_args):
        """``fn`` over [L, ...] arguments as one program per device: each device group runs its
        lanes (and, with batch splits, its slice of every update's batch)."""
        if layout.devices == 1:
            return fn
        spec = jax.sharding.PartitionSpec(DV.LANE)
        return jax.shard_map(fn, mesh=layout.mesh, in_specs=(spec,) * n_args, out_specs=spec, check_vma=False)

    def act(learner: Learner, values: Values, eps_frl, beta, active, limit):
        """``eps_frl`` [L, 1]: frl's exploration rate; ``beta`` [L]: the follow-the-teacher
        probability for this chunk; ``limit`` int32 [L]: each lane's request budget (its
        conversations stand still once it is reached, so a lane ends at its budget exactly)."""
        keys = jax.vmap(lambda k: jax.random.split(k, 3))(learner.key)  # [L, 3, 2]
        next_key, k_roll, k_bank = keys[:, 0], keys[:, 1], keys[:, 2]

        def body(carry, k):
            ps = carry
            conv = ps.conv
            legal = jax.vmap(proto.legal)(ps)
            q, logit = net_lanes(learner.params, planes(conv.world.cells, conv.world.agent), conv.world.inventory,
                                 CV.intention(conv))
            if algo.silent:
                eps = jnp.broadcast_to(eps_frl, (nl, n_worlds))
            else:
                eps = jnp.where(conv.executing, values.eps_exec[:, None], values.eps_talk[:, None])
            ks = jax.vmap(jax.random.split)(k)
            u, gate = jax.vmap(functools.partial(choose, gated=algo.gated))(q, logit, legal, values, eps, ks[:, 0])
            ps, em = jax.vmap(proto.micro_step)(ps, u, gate, ks[:, 1], values, limit)
            return ps, em

        step_keys = jax.vmap(lambda k: jax.random.split(k, chunk))(k_roll).transpose(1, 0, 2)  # [chunk, L, 2]
        ps, em = jax.lax.scan(body, learner.proto.replace(beta=beta), step_keys)
        em = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), em)  # [L, chunk, B, ...]
        # inactive lanes (budget spent) keep their state and write nothing
        em = em.replace(transition=em.transition.replace(valid=em.transition.valid & active[:, None, None]),
                        exec=em.exec.replace(valid=em.exec.valid & active[:, None, None]),
                        outcome=em.outcome.replace(valid=em.outcome.valid & active[:, None, None]))
        replay = jax.vmap(RB.insert_emission)(learner.replay, em)
        ps = jax.vmap(proto.refresh_bank)(ps, k_bank)
        ps = trees.where(active, ps, learner.proto)
        ep = em.episode
        ev = ep.valid & active[:, None, None]
        f32 = lambda x: x.astype(jnp.float32)  # noqa: E731
        stats = jnp.stack([
            f32(ev).sum((1, 2)), f32(ev & ep.success).sum((1, 2)), jnp.where(ev, f32(ep.requests), 0).sum((1, 2)),
            jnp.where(ev, ep.cost, 0).sum((1, 2)), jnp.where(ev, f32(ep.steps), 0).sum((1, 2)),
            f32(em.instructive + em.evaluative + em.rewards).sum((1, 2)), f32(em.instructive).sum((1, 2)),
            f32(em.evaluative).sum((1, 2)), f32(em.stepped).sum((1, 2)),
            f32(em.accepted).sum((1, 2))], axis=1)
        stats = jnp.where(active[:, None], stats, 0.0)  # a lane past its budget adds nothing
        levels = jnp.where(active[:, None], em.levels.sum((1, 2)), 0)
        oc = em.outcome  # ended executions: per executed intention, how many and how many satisfied
        ended = jax.nn.one_hot(oc.intention, T.N_TASKS) * f32(oc.valid & active[:, None, None])[..., None]
        execs = jnp.stack([ended.sum((1, 2)), (ended * oc.score[..., None]).sum((1, 2))], axis=1)  # [L, 2, tasks]
        return learner.replace(proto=ps, replay=replay, key=next_key), (stats, levels, execs)

    act = jax.jit(on_mesh(act, 6), donate_argnums=(0,))
    lane_losses = lane_losses_for(terms, config.imitation_loss, config.td_corrected, config.margin_over)
    # kernels='fast' also leaves out arithmetic whose result no loss term reads, where a batch's
    # kinds sit at known places (fixed batch_shares: transitions, then executions, then outcomes,
    # and no batch split): the target network's forward pass on non-TRANSITION records, and the
    # backward pass of OUTCOME records through the shared layers when the success head is detached.
    known_parts = config.kernels == "fast" and shares is not None and splits == 1
    counts = RB.share_counts(batch, shares) if known_parts else (0, 0, 0)
    n_transition = counts[0]
    n_outcome = counts[2] if config.success_head == "detached" and counts[2] < batch else 0

    def update(learner: Learner, values: Values, active):
        keys = jax.vmap(jax.random.split)(learner.key)
        full, full_weight = jax.vmap(functools.partial(RB.sample, batch=batch, shares=shares))(learner.replay,
                                                                                                keys[:, 1])
        if splits > 1:  # every device of a group draws the whole batch (same key) and takes its slice
            start = jax.lax.axis_index(DV.BATCH) * local_batch
            recs, weight = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, local_batch, axis=1),
                                        (full, full_weight))
        else:
            recs, weight = full, full_weight
        grid = planes(recs.cells, recs.agent.astype(jnp.int32))
        if terms.td:
            nt = n_transition or local_batch  # only TRANSITION records have a TD target
            head = lambda x: x[:, :nt]  # noqa: E731
            q_next, _ = net_lanes(learner.target, planes(head(recs.next_cells), head(recs.next_agent).astype(jnp.int32)),
                                  head(recs.next_inventory), head(recs.next_intention))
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
            return terms_[:, len(LOSS_NAMES) - 1].sum(), terms_  # [L, 10]

        grads, terms_ = jax.grad(loss_fn, has_aux=True)(learner.params)
        if splits > 1:  # the slices' gradients (and terms) add up to the whole batch's
            grads, terms_ = jax.lax.psum((grads, terms_), DV.BATCH)
        step, opt_state = jax.vmap(adam.update)(grads, learner.opt_state)
        params = jax.tree.map(lambda p, s: p - values.lr.reshape((-1,) + (1,) * (p.ndim - 1)) * s,
                              learner.params, step)
        params = trees.where(active, params, learner.params)
        opt_state = trees.where(active, opt_state, learner.opt_state)
        return learner.replace(params=params, opt_state=opt_state, key=keys[:, 0],
                               updates=learner.updates + active.astype(jnp.int32)), terms_

    update = jax.jit(on_mesh(update, 3), donate_argnums=(0,))

    @functools.partial(jax.jit, donate_argnums=(0,))
    def sync_target(learner: Learner, active):
        return learner.replace(target=trees.where(active, jax.tree.map(jnp.copy, learner.params), learner.target))

    evaluate_one, heldout_one = _evaluation(evaluation_config(config))

    def lane_of(tree, lane):
        """One lane's slice of ``tree``, on the first device (evaluation runs on one device)."""
        return jax.device_put(jax.tree.map(lambda x: x[lane], tree), layout.mesh.devices.flat[0])

    def evaluate(learner: Learner, values: Values, lane: int):
        return evaluate_one(lane_of(learner.params, lane), lane_of(values, lane), lane_of(learner.proto.known, lane))

    def heldout(learner: Learner, lane: int):
        return heldout_one(lane_of(learner.params, lane))

    return Trainer(config=config, proto=proto, terms=terms, lanes=lanes, init=init, act=act, update=update,
                   sync_target=sync_target, evaluate=evaluate, heldout=heldout, layout=layout, place=layout.place)


def stack_values(values: list[Values]) -> Values:
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *values)


def metric_columns() -> tuple[str, ...]:
    return (("lane", "requests", "episodes", "primitive_steps", "micro_steps", "updates", "eval_success",
             "eval_root_primitive_share", "train_success", "requests_per_episode", "cost_per_episode",
             "live_accuracy", "instructive_requests", "evaluative_requests", "heldout_nav_accuracy",
             "heldout_other_accuracy", "beta")
            + tuple(f"level_{x}" for x in ("I", "II", "III", "IV"))
            + tuple(f"loss_{n}" for n in LOSS_NAMES) + DIAG_NAMES
            + tuple(f"rho_{n}" for n in T.NAMES) + ("executions", "exec_success")
            + tuple(f"executions_{n}" for n in T.NAMES) + tuple(f"exec_success_{n}" for n in T.NAMES)
            + ("wall_s",))


class Run:
    """A training run: the learner state plus the Python-side counters of the driver loop.

    ``step()`` runs one chunk (acting, then its updates); ``run()`` loops until every lane has
    spent its budget, evaluating each lane at requests 0, eval_every, 2 * eval_every, ... and at
    the end of its budget.  Everything needed to continue exactly is in ``learner`` and
    ``counters`` (see ``state_dict``)."""

    def __init__(self, config: Config, key, values: Values | list[Values] | None = None, lanes: int | None = None,
                 trainer: Trainer | None = None, keys=None, log: Callable[[str], None] | None = None):
        self.config = config
        self.log = log or (lambda message: None)  # told what the run is doing (``experiments/run.py``)
        if values is None:
            values = [config.values()] * (lanes or config.seeds)
        if isinstance(values, Values) and jnp.ndim(values.lr) == 0:
            values = [values] * (lanes or config.seeds)
        self.values = stack_values(values) if isinstance(values, list) else values
        self.lanes = int(self.values.lr.shape[0])
        self.trainer = trainer or make_train(config, self.lanes)
        self.updates_per_chunk = max(1, int(round(config.replay_ratio * config.n_worlds * config.chunk
                                                  / config.batch_size)))
        lane_keys = self.lane_keys(key, self.lanes) if keys is None else keys
        t0 = time.perf_counter()
        self.learner = self.trainer.init(lane_keys)
        jax.block_until_ready(self.learner)
        self.counters = {
            "chunks": 0, "updates": 0, "wall_s": 0.0, "compile_s": 0.0, "init_s": time.perf_counter() - t0, "eval_s": 0.0,
            "next_eval": [0] * self.lanes, "done": [False] * self.lanes,
            "acc_stats": np.zeros((self.lanes, len(STAT_NAMES))), "acc_levels": np.zeros((self.lanes, 4)),
            "acc_execs": np.zeros((self.lanes, 2, T.N_TASKS)),
            "acc_losses": np.zeros((self.lanes, len(LOSS_NAMES) + len(DIAG_NAMES))), "acc_updates": np.zeros(self.lanes),
            "tot_stats": np.zeros((self.lanes, len(STAT_NAMES))), "update_credit": [0.0] * self.lanes,
        }
        self.rows: list[dict] = []

    @staticmethod
    def lane_keys(key, lanes):
        """One key per lane, from the training stream of ``key`` (disjoint from the stream whose
        keys draw the evaluation layouts)."""
        train = W.stream(key, "train")
        return jax.vmap(lambda i: jax.random.fold_in(train, i))(jnp.arange(lanes))

    # -- the loop ---------------------------------------------------------------------------------
    def requests(self) -> np.ndarray:
        return np.asarray(self.learner.proto.requests)

    def active(self) -> np.ndarray:
        return ~np.asarray(self.counters["done"])

    def finished(self) -> bool:
        return all(self.counters["done"])

    def frl_eps(self) -> jax.Array:
        c = self.config
        frac = np.clip(self.requests() / (c.frl_eps_fraction * c.budget), 0.0, 1.0)
        return jnp.asarray(c.frl_eps_start + frac * (c.frl_eps_end - c.frl_eps_start), jnp.float32)

    def updates_due(self, stats) -> np.ndarray:
        """Updates of each lane (int [L]) after a chunk whose statistics are ``stats``
        [L, STAT_NAMES]: replay_ratio gradient samples per micro-step (``updates_per_chunk``), or
        per request the lane made in the chunk, its fraction carried to the next chunk; 0 for a
        lane past its budget.  A lane with fewer updates due than another is masked out of the
        extra ones (its parameters and optimizer stay), so each lane gets its own schedule."""
        c, active = self.config, self.active()
        if c.update_unit == "micro_step":
            return np.where(active, self.updates_per_chunk, 0)
        credit = np.asarray(self.counters["update_credit"], np.float64)
        credit = credit + c.replay_ratio * stats[:, STAT_NAMES.index("requests")] / c.batch_size
        n = np.where(active, np.floor(credit), 0).astype(int)
        self.counters["update_credit"] = (credit - n).tolist()
        return n

    def beta(self) -> np.ndarray:
        """The follow-the-teacher probability of each lane now (SPEC 6b schedule)."""
        return self.config.beta_at(self.requests())

    def step(self):
        """One chunk: the evaluations that are due, acting, then this chunk's updates."""
        self._evaluate_due()
        if self.finished():
            return
        t0 = time.perf_counter()
        first = self.counters["chunks"] == 0
        if first:
            self.log("compiling the acting chunk and the update (the first chunk)")
        stats = self._act()
        if self.learning_started():
            self._learn(self.updates_due(stats))
        jax.block_until_ready(self.learner.params)
        self.counters["compile_s" if first else "wall_s"] += time.perf_counter() - t0
        self.counters["chunks"] += 1
        for lane, spent in enumerate(self.requests() >= self.config.budget):
            if spent:
                self.counters["done"][lane] = True
        self._evaluate_due(final=True)

    # -- the work of a chunk ----------------------------------------------------------------------
    def _act(self) -> np.ndarray:
        """One chunk of acting in every active lane; adds its statistics to the counters and
        returns them (float [L, STAT_NAMES])."""
        self.learner, (stats, levels, execs) = self.trainer.act(
            self.learner, self.values, self.frl_eps()[:, None], jnp.asarray(self.beta()), jnp.asarray(self.active()),
            jnp.full(self.lanes, self.config.budget, jnp.int32))
        stats = np.asarray(stats)
        self.counters["acc_stats"] += stats
        self.counters["tot_stats"] += stats
        self.counters["acc_levels"] += np.asarray(levels)
        self.counters["acc_execs"] += np.asarray(execs)
        return stats

    def learning_started(self) -> bool:
        """Every lane's replay holds at least ``learning_starts`` records (and one at least)."""
        return int(np.min(np.asarray(RB.total(self.learner.replay)))) >= max(self.config.learning_starts, 1)

    def _learn(self, due: np.ndarray):
        """``due`` [L] updates per lane (the lanes with fewer due are masked out of the later
        ones), each lane's target synced after every ``target_every``-th of its updates.  The
        schedule is computed on the host from the update counts at the chunk's start, so nothing
        waits for the device between updates; the loss terms come back once, after the chunk."""
        tr, every = self.trainer, self.config.target_every
        before = np.asarray(self.learner.updates)
        terms, masks = [], []
        for i in range(int(due.max(initial=0))):
            mask = due > i  # lanes that still have an update due in this chunk
            self.learner, lterms = tr.update(self.learner, self.values, jnp.asarray(mask))
            terms.append(lterms)
            masks.append(mask)
            sync = mask & ((before + i + 1) % every == 0)  # a masked lane has made updates 0..i of this chunk
            if sync.any():
                self.learner = tr.sync_target(self.learner, jnp.asarray(sync))
        self.counters["updates"] += len(terms)
        for lterms, mask in zip(jax.device_get(terms), masks):
            self.counters["acc_losses"] += np.asarray(lterms) * mask[:, None]
            self.counters["acc_updates"] += mask

    def _evaluate_due(self, final=False):
        t0 = time.perf_counter()
        try:
            self._evaluate_due_lanes(final)
        finally:
            self.counters["eval_s"] = self.counters.get("eval_s", 0.0) + time.perf_counter() - t0

    def _evaluate_due_lanes(self, final):
        c = self.config
        req = self.requests()
        for lane in range(self.lanes):
            at_end = self.counters["done"][lane] and self.counters["next_eval"][lane] is not None
            if (self.counters["next_eval"][lane] is not None and req[lane] >= self.counters["next_eval"][lane]) or \
                    (final and at_end):
                self._record(lane)
                if self.counters["done"][lane]:
                    self.counters["next_eval"][lane] = None
                else:
                    self.counters["next_eval"][lane] = (int(req[lane]) // c.eval_every + 1) * c.eval_every

    def _record(self, lane):
        if not self.rows:
            self.log(f"evaluating on {self.config.eval_layouts} unseen layouts and {self.config.heldout_states} "
                     "held-out states (the first time compiles the evaluator and builds the held-out set)")
        ev = self.trainer.evaluate(self.learner, self.values, lane)
        rate = ev.rate
        acc = dict(zip(STAT_NAMES, self.counters["acc_stats"][lane]))  # since the previous point
        tot = dict(zip(STAT_NAMES, self.counters["tot_stats"][lane]))  # since the start
        ep = max(acc["episodes"], 1.0)
        nupd = self.counters["acc_updates"][lane]
        row = {"lane": lane, "requests": int(self.requests()[lane]), "episodes": int(tot["episodes"]),
               "primitive_steps": int(np.asarray(self.learner.proto.conv.world.steps[lane]).sum() + tot["episode_steps"]),
               "micro_steps": int(tot["micro_steps"]), "updates": int(np.asarray(self.learner.updates)[lane]),
               "eval_success": rate, "eval_root_primitive_share": ev.root_primitive_share,
               "train_success": acc["successes"] / ep if acc["episodes"] else float("nan"),
               "requests_per_episode": acc["episode_requests"] / ep if acc["episodes"] else float("nan"),
               "cost_per_episode": acc["episode_cost"] / ep if acc["episodes"] else float("nan"),
               "live_accuracy": acc["accepted"] / acc["instructive"] if acc["instructive"] else float("nan"),
               "instructive_requests": int(acc["instructive"]), "evaluative_requests": int(acc["evaluative"]),
               "beta": float(self.beta()[lane])}
        row["heldout_nav_accuracy"], row["heldout_other_accuracy"] = self.trainer.heldout(self.learner, lane)
        lv = self.counters["acc_levels"][lane]
        for i, name in enumerate(("I", "II", "III", "IV")):
            row[f"level_{name}"] = int(lv[i])
        for i, name in enumerate(tuple(f"loss_{n}" for n in LOSS_NAMES) + DIAG_NAMES):
            row[name] = self.counters["acc_losses"][lane, i] / nupd if nupd else float("nan")
        rho = np.asarray(self.learner.proto.rho[lane])
        for i, name in enumerate(T.NAMES):
            row[f"rho_{name}"] = float(rho[i])
        n_exec, n_ok = self.counters["acc_execs"][lane]
        row["executions"] = int(n_exec.sum())
        row["exec_success"] = float(n_ok.sum() / n_exec.sum()) if n_exec.sum() else float("nan")
        for i, name in enumerate(T.NAMES):
            row[f"executions_{name}"] = int(n_exec[i])
        for i, name in enumerate(T.NAMES):
            row[f"exec_success_{name}"] = float(n_ok[i] / n_exec[i]) if n_exec[i] else float("nan")
        row["wall_s"] = self.counters["wall_s"] + self.counters["compile_s"]
        self.rows.append(row)
        self.counters["acc_stats"][lane] = 0
        self.counters["acc_levels"][lane] = 0
        self.counters["acc_execs"][lane] = 0
        self.counters["acc_losses"][lane] = 0
        self.counters["acc_updates"][lane] = 0

    def run(self, progress: Callable[[dict], None] | None = None, stop_after_chunks: int | None = None):
        """Loop chunks until every lane spent its budget (or ``stop_after_chunks`` chunks)."""
        n = 0
        while not self.finished():
            self.step()
            n += 1
            if progress is not None:
                progress(self.progress())
            if stop_after_chunks is not None and n >= stop_after_chunks:
                break
        return self

    def progress(self) -> dict:
        req = self.requests()
        wall = max(self.counters["wall_s"], 1e-9)
        done_req = float(np.minimum(req, self.config.budget).sum())
        rate = (float(self.counters["tot_stats"][:, STAT_NAMES.index("requests")].sum()) / wall) if self.counters["chunks"] > 1 else float("nan")
        left = self.lanes * self.config.budget - done_req
        latest = {}
        for r in self.rows:
            latest[r["lane"]] = r["eval_success"]
        return {"requests": req.tolist(), "budget": self.config.budget, "requests_per_s": rate,
                "eta_s": left / rate if rate == rate and rate > 0 else float("nan"),
                "eval_success": [latest.get(l) for l in range(self.lanes)], "chunks": self.counters["chunks"],
                "updates": self.counters["updates"]}

    def curves(self, metric: str = "eval_success") -> tuple[np.ndarray, np.ndarray]:
        """(requests [L, P], metric [L, P]) at each lane's evaluation points (NaN-padded)."""
        per = [[r for r in self.rows if r["lane"] == l] for l in range(self.lanes)]
        p = max(len(x) for x in per)
        req = np.full((self.lanes, p), np.nan)
        val = np.full((self.lanes, p), np.nan)
        for l, rows in enumerate(per):
            for i, r in enumerate(rows):
                req[l, i], val[l, i] = r["requests"], r[metric]
        return req, val


@dataclasses.dataclass
class TrainResult:
    """What ``train`` and ``sweep`` return: curves as arrays and a tidy table of rows."""

    config: Config
    requests: np.ndarray  # [..., P] requests at each evaluation point
    eval_success: np.ndarray  # [..., P]
    table: list[dict]
    run: Run
    costs: list | None = None

    @property
    def final_success(self) -> np.ndarray:
        """Success at each learner's last evaluation, shape eval_success.shape[:-1]."""
        flat = self.eval_success.reshape(-1, self.eval_success.shape[-1])
        last = np.array([row[~np.isnan(row)][-1] for row in flat])
        return last.reshape(self.eval_success.shape[:-1])


def train(config: Config, key, values: Values | None = None, progress=None) -> TrainResult:
    """Train ``config.seeds`` independent learners (one compiled program) until each has spent
    ``config.budget`` requests.  Curves have shape [seeds, points]."""
    run = Run(config, key, values).run(progress)
    req, succ = run.curves()
    return TrainResult(config=config, requests=req, eval_success=succ, table=run.rows, run=run)


def sweep(config: Config, costs, seeds: int | None = None, key=None, values: Values | None = None,
          progress=None) -> TrainResult:
    """Sweep cost coefficients x seeds in one compiled program (lanes = costs x seeds).

    ``costs``: a list of (cost_correct, cost_wrong, cost_evaluate) triples or dicts of Values
    fields.  Seed s of every cost setting starts from the same key (common random numbers).
    Curves have shape [len(costs), seeds, points]; ``table`` rows carry cost and seed columns."""
    seeds = seeds or config.seeds
    key = jax.random.PRNGKey(0) if key is None else key
    if not costs:
        raise ValueError("costs must list at least one setting")
    base = values or config.values()
    lane_values = []
    for c in costs:
        kw = dict(c) if isinstance(c, dict) else dict(zip(("cost_correct", "cost_wrong", "cost_evaluate"), c))
        v = Values.make(**({f.name: float(getattr(base, f.name)) for f in dataclasses.fields(Values)} | kw))
        lane_values += [v] * seeds
    n = len(costs)
    # lane = cost_index * seeds + seed; seed s shares its key across cost settings
    run = Run(config, key, lane_values, keys=jnp.concatenate([Run.lane_keys(key, seeds)] * n)).run(progress)
    req, succ = run.curves()
    for r in run.rows:
        ci, s = divmod(r["lane"], seeds)
        r["cost_index"], r["seed"] = ci, s
        r["cost_correct"], r["cost_wrong"], r["cost_evaluate"] = (float(getattr(lane_values[r["lane"]], f))
                                                                  for f in ("cost_correct", "cost_wrong", "cost_evaluate"))
    return TrainResult(config=config, requests=req.reshape(n, seeds, -1), eval_success=succ.reshape(n, seeds, -1),
                       table=run.rows, run=run, costs=list(costs))
