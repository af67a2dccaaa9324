"""The trainer (SPEC 6): one learner configured per algorithm, compiled end to end.

``make_train(config)`` builds pure jitted pieces over a leading *lane* axis L (one lane = one
independent learner: a seed, or a seed x swept-values pair):

  init(keys [L]) -> Learner [L]
  act(learner, values, eps_frl, beta, active, limit) -> (learner, (stats, levels, executions))
        a chunk of micro-steps (scan, forward passes only) for every world of every lane,
        inserted into the replay
  update(learner, values, active) -> (learner, losses)           one fused update per lane
        (update_program.py)

The Python driver (``driver.Run``) calls them between progress reports, evaluations and checkpoints: on
XLA:CPU a convolution's backward pass inside ``lax.scan`` ran 13-20x slower than the same update
called from Python (measured on the pinned JAX, docs/presets.md), so updates are never scanned.
The network's convolutions are unrolled per lane (``Config.lane_map='unroll'``): vmapping them
over per-lane weights ran 2-3x slower.  With ``Config.idle_lanes='skip'`` a lane with nothing due
(its budget spent, or fewer updates due in the chunk than another lane's) is left out of the
arithmetic by ``lax.cond`` on its flag (docs/performance.md, "Idle lanes").

The names of act's statistics and of a metric row's columns (``STAT_NAMES``, ``metric_columns``,
``DO_COLUMNS``, ``CALIB_PARTS``) live in metric_rows.py, the compiled test-time evaluation
(``evaluation_config``, ``_evaluation``) in evaluation_programs.py; both are importable from here
too (``__all__``).
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import conversation as CV
from . import devices as DV
from . import network as N
from . import protocol as P
from . import recycle as RC
from . import replay as RB
from . import tasks as T
from . import trees
from . import update_program as UP
from . import world as W
from .algorithms import Terms
from .config import Config, Values
from .decisions import DO, NOT_DO
from .evaluation_programs import evaluation_config
from .evaluation_programs import programs as _evaluation  # looked up here by _build (a test replaces it)
from .learner import Learner, choose
from .metric_rows import CALIB_PARTS, DO_COLUMNS, STAT_NAMES, metric_columns

__all__ = ["Trainer", "program_config", "make_train", "stack_values",  # this module's
           "STAT_NAMES", "metric_columns", "DO_COLUMNS", "CALIB_PARTS",  # metric_rows.py's
           "evaluation_config"]  # evaluation_programs.py's (and _evaluation, its programs)


class Trainer(NamedTuple):
    config: Config  # the program part of the configuration (its schedule at the defaults)
    proto: P.Protocol
    terms: Terms
    lanes: int
    init: Callable
    act: Callable
    update: Callable
    sync_target: Callable
    recycle: Callable  # (learner, threshold [L], active [L]) -> (learner, units recycled [L, layers]): recycle.program
    evaluate: Callable  # (learner, values, lane) -> (success rate, success [n])
    heldout: Callable  # (learner, lane) -> (navigation accuracy, other accuracy) on expert-labelled states
    layout: DV.Layout  # the devices the lanes live on
    place: Callable  # a learner (e.g. restored from a checkpoint) laid out on them


def program_config(config: Config) -> Config:
    """``config`` with its schedule at the defaults: the schedule (``ScheduleConfig``) only steers
    the Python driver, so trainers that differ only there share one compiled program."""
    return config.replace(schedule=_DEFAULT_SCHEDULE)


_DEFAULT_SCHEDULE = Config().schedule


def make_train(config: Config, lanes: int | None = None) -> Trainer:
    """The jitted pieces of ``config`` for ``lanes`` learners (default ``config.seeds``).
    Built once per process for each program (configurations differing only in their schedule
    share it)."""
    return _build(program_config(config), lanes or config.seeds)


class _Parts(NamedTuple):
    """What the programs of one trainer share (``_parts``)."""

    config: Config
    proto: P.Protocol
    net: Any
    adam: Any
    shares: tuple | None  # batch_shares, None for 'uniform'
    layout: DV.Layout
    local_batch: int  # records of an update's batch on one device
    net_lanes: Callable  # (params [L, ...], grid, inventory, intention [L, B, ...]) -> (q, logit)
    planes: Callable  # [L, B, 10, 10] cells, [L, B, 2] agent -> [L, B, 10, 10, 16]
    on_mesh: Callable  # (fn, n_args) -> fn as one program per device group


def _parts(config: Config, lanes: int) -> _Parts:
    """The protocol, network, optimizer and device layout of ``config`` for ``lanes`` lanes, and
    the network applied to every lane."""
    proto = P.make(config)
    net = N.for_config(config)
    adam = optax.scale_by_adam()
    if config.grad_clip > 0:  # per learner: the update is vmapped over lanes
        adam = optax.chain(optax.clip_by_global_norm(config.grad_clip), adam)
    shares = None if config.batch_shares == "uniform" else config.batch_shares
    batch = config.batch_size
    vmap_lanes = config.lane_map == "vmap"
    layout = DV.Layout(lanes, batch, config.devices)
    local_batch = batch // layout.batch_splits

    def net_lanes(params, grid, inventory, intention, active=None):
        """The network for every lane: params [L, ...], inputs [L, B, ...].  ``active`` [L]
        (``idle_lanes='skip'``, unrolled lanes only): a lane that is not active gets zeros and
        none of the arithmetic (``lax.cond`` on its flag)."""
        if vmap_lanes:
            return jax.vmap(lambda p, g, i, t: net.apply({"params": p}, g, i, t))(params, grid, inventory, intention)
        apply = lambda p, g, i, t: net.apply({"params": p}, g, i, t)  # noqa: E731
        outs = [trees.cond_or_zeros(apply, None if active is None else active[l], jax.tree.map(lambda x: x[l], params),
                                    grid[l], inventory[l], intention[l])
                for l in range(grid.shape[0])]
        return jnp.stack([o[0] for o in outs]), jnp.stack([o[1] for o in outs])

    def on_mesh(fn, n_args):
        """``fn`` over [L, ...] arguments as one program per device: each device group runs its
        lanes (and, with batch splits, its slice of every update's batch)."""
        if layout.devices == 1:
            return fn
        spec = jax.sharding.PartitionSpec(DV.LANE)
        return jax.shard_map(fn, mesh=layout.mesh, in_specs=(spec,) * n_args, out_specs=spec, check_vma=False)

    return _Parts(config=config, proto=proto, net=net, adam=adam, shares=shares, layout=layout,
                  local_batch=local_batch, net_lanes=net_lanes, planes=jax.vmap(jax.vmap(W.planes)), on_mesh=on_mesh)


@functools.lru_cache(maxsize=8)
def _net_init(net) -> Callable:
    """``keys [L] -> params [L, ...]``: fresh parameters of ``net`` per lane, one compiled program
    per network shared by every trainer that uses it."""
    return jax.jit(jax.vmap(lambda k: net.init(k, *N.dummy_inputs())["params"]))


def _init_program(c: _Parts) -> Callable:
    """``init(keys [L]) -> Learner [L]``: fresh networks (target = a copy), optimizer, protocol
    and an empty replay per lane.  The network's initialisation and the layouts come from
    programs shared by every trainer of that network and those layout shapes (``_net_init``,
    ``Protocol.banks``); only the assembly is this trainer's own program, so a new configuration
    compiles a few seconds less."""
    config, net, adam, proto, layout = c.config, c.net, c.adam, c.proto, c.layout
    net_init = _net_init(net)

    @functools.partial(jax.jit, out_shardings=layout.lane_sharding if layout.devices > 1 else None)
    def assemble(params, start, bank, k_run):
        def one(params, start, bank, k_run):
            return Learner(params=params, target=jax.tree.map(jnp.copy, params), opt_state=adam.init(params),
                           proto=proto.start(start, bank), replay=RB.init(config.replay_segments), key=k_run,
                           updates=jnp.int32(0))
        return jax.vmap(one)(params, start, bank, k_run)

    def init(keys):
        split = P._split_lanes(keys, 3)  # per lane: network, protocol, run keys
        start, bank = proto.banks(split[:, 1])
        # (several processes: each computes every lane's parts, and the assembly keeps its own)
        return assemble(*layout.host_args((net_init(split[:, 0]), start, bank, split[:, 2])))

    return init


def _do_diagnostics(q, q_com, logit, legal, executing, tau, greedy):
    """[do]'s diagnostics of one micro-step of every lane [L, B]: over the talking decisions
    where [do] is legal, their count, where the classifier's mask was open, where the greedy
    decision was [do] there, and the sums of Q([do]) - the best talking Q where the mask was open
    and over all of them (jcom 'head': Q_com([do]) against Q_com of the talking decision Q picks).
    Returns float32 [L, 5] (the last five STAT_NAMES)."""
    do_legal = legal[..., DO] & ~executing
    mask_open = do_legal & (jax.nn.sigmoid(logit) >= tau[:, None])
    if q_com is None:
        gap = q[..., DO] - jnp.max(jnp.where(legal & NOT_DO, q, -jnp.inf), axis=-1)
    else:
        say = jnp.argmax(jnp.where(legal & NOT_DO, q, -jnp.inf), axis=-1)
        gap = q_com[..., DO] - jnp.take_along_axis(q_com, say[..., None], axis=-1)[..., 0]
    gap = jnp.where(do_legal, gap, 0.0)
    return jnp.stack([do_legal.sum(1), mask_open.sum(1), (mask_open & (greedy == DO)).sum(1),
                      jnp.where(mask_open, gap, 0.0).sum(1), gap.sum(1)], axis=1).astype(jnp.float32)


def _own_decisions(ch, own, conv, legal, logit, tau, do_rule: str, own_mode: str):
    """The choices ``ch`` [L, B] with the learner's own episodes' (``own`` bool [L, B]) replaced:
    its greedy decisions there, the mask unexplored; with ``own_mode='execute'`` its first
    decision of the episode is [do] of the main task (the gate opened for it)."""
    mask = jax.nn.sigmoid(logit) >= tau[:, None]
    u = jnp.where(own, ch.greedy, ch.u)
    gate = jnp.where(own, mask if do_rule != "none" else ch.gate, ch.gate)
    if own_mode == "execute":
        first = own & (conv.decisions == 0) & (conv.depth == 1) & legal[..., DO]
        u, gate = jnp.where(first, DO, u), gate | first
    return ch._replace(u=u, gate=gate)


def _act_program(c: _Parts, skip: bool = False) -> Callable:
    """``act(learner, values, eps_frl, beta, active, limit)``: one chunk of micro-steps of every
    world of every lane, inserted into the replay (see ``act``'s own docstring); ``skip``: a lane
    that is not active has its network's forward passes left out (lax.cond, unrolled lanes)."""
    proto, net_lanes, planes = c.proto, c.net_lanes, c.planes
    algo = proto.algo
    nl, n_worlds, chunk = c.layout.lanes_per_group, c.config.n_worlds, c.config.chunk
    pick = functools.partial(choose, rule=c.config.do_rule, do_explore=c.config.do_explore)
    hindsight = c.config.success_labels == "hindsight" and algo.terms.success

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
                                 CV.intention(conv), active if skip else None)
            if algo.silent:
                eps = jnp.broadcast_to(eps_frl, (nl, n_worlds))
            else:
                eps = jnp.where(conv.executing, values.eps_exec[:, None], values.eps_talk[:, None])
            ks = jax.vmap(jax.random.split)(k)
            q, q_com = N.split_q(q)
            ch = jax.vmap(pick)(q, logit, legal, values, eps, ks[:, 0], q_com=q_com)
            if c.config.own_episodes > 0:
                ch = _own_decisions(ch, jax.vmap(jax.vmap(proto.own))(conv), conv, legal, logit, values.tau,
                                    c.config.do_rule, c.config.own_mode)
            do_stats = _do_diagnostics(q, q_com, logit, legal, conv.executing, values.tau, ch.greedy)
            ps, em = jax.vmap(proto.micro_step)(ps, ch.u, ch.gate, ks[:, 1], values, limit, ch.greedy)
            em_active = jnp.sum(em.stepped, axis=1) > 0  # a lane held at its limit adds no diagnostics
            return ps, (em, jnp.where(em_active[:, None], do_stats, 0.0))

        step_keys = jax.vmap(lambda k: jax.random.split(k, chunk))(k_roll).transpose(1, 0, 2)  # [chunk, L, 2]
        ps, (em, do_stats) = jax.lax.scan(body, learner.proto.replace(beta=beta), step_keys)
        em = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), em)  # [L, chunk, B, ...]
        # inactive lanes (budget spent) keep their state and write nothing
        em = em.replace(transition=em.transition.replace(valid=em.transition.valid & active[:, None, None]),
                        exec=em.exec.replace(valid=em.exec.valid & active[:, None, None]),
                        outcome=em.outcome.replace(valid=em.outcome.valid & active[:, None, None]),
                        hindsight=em.hindsight.replace(valid=em.hindsight.valid & active[:, None, None, None]))
        replay = jax.vmap(functools.partial(RB.insert_emission, hindsight=hindsight))(learner.replay, em)
        do_sums = do_stats.sum(0)  # [L, 5]
        ps = jax.vmap(proto.refresh_bank)(ps, k_bank)
        ps = trees.where(active, ps, learner.proto)
        ep = em.episode
        ev = ep.valid & active[:, None, None]
        f32 = lambda x: x.astype(jnp.float32)  # noqa: E731
        lane_sum = lambda x: x.sum((1, 2))  # noqa: E731  [L, chunk, B] -> [L]
        named = {
            "episodes": lane_sum(f32(ev)),
            "successes": lane_sum(f32(ev & ep.success)),
            "episode_requests": lane_sum(jnp.where(ev, f32(ep.requests), 0)),
            "episode_cost": lane_sum(jnp.where(ev, ep.cost, 0)),
            "episode_steps": lane_sum(jnp.where(ev, f32(ep.steps), 0)),
            "requests": lane_sum(f32(em.instructive + em.evaluative + em.rewards)),
            "instructive": lane_sum(f32(em.instructive)),
            "evaluative": lane_sum(f32(em.evaluative)),
            "micro_steps": lane_sum(f32(em.stepped)),
            "accepted": lane_sum(f32(em.accepted)),
        } | dict(zip(STAT_NAMES[-5:], do_sums.T))
        stats = jnp.stack([named[n] for n in STAT_NAMES], axis=1)  # [L, STAT_NAMES], read back by name
        stats = jnp.where(active[:, None], stats, 0.0)  # a lane past its budget adds nothing
        levels = jnp.where(active[:, None], em.levels.sum((1, 2)), 0)
        oc = em.outcome  # ended executions: per executed intention, how many and how many satisfied
        ended = jax.nn.one_hot(oc.intention, T.N_TASKS) * f32(oc.valid & active[:, None, None])[..., None]
        execs = jnp.stack([ended.sum((1, 2)), (ended * oc.score[..., None]).sum((1, 2))], axis=1)  # [L, 2, tasks]
        return learner.replace(proto=ps, replay=replay, key=next_key), (stats, levels, execs)

    return jax.jit(c.on_mesh(act, 6), donate_argnums=(0,))


@functools.lru_cache(maxsize=16)
def _build(config: Config, lanes: int) -> Trainer:
    c = _parts(config, lanes)
    proto, layout = c.proto, c.layout
    init, act, update = _init_program(c), _act_program(c), UP.program(c)
    # idle_lanes='skip': act's lax.cond per lane and micro-step cost 1.29x a chunk with every lane
    # active (benchmarks/idle_lanes.py), so that program runs only once a lane has spent its
    # budget (compiled then); the update's per-lane cond is the faster even with all active
    act_some = _act_program(c, skip=True) if config.idle_lanes == "skip" and config.lane_map == "unroll" else None

    @functools.partial(jax.jit, donate_argnums=(0,))
    def sync_target(learner: Learner, active):
        return learner.replace(target=trees.where(active, jax.tree.map(jnp.copy, learner.params), learner.target))

    recycle = RC.program(c.net, config.batch_size, c.on_mesh)
    evaluate_one, heldout_one = _evaluation(evaluation_config(config))

    def evaluate(learner: Learner, values: Values, lane: int):
        """One lane's evaluation, on one device (None on a process that does not hold the lane)."""
        mine = layout.lane_local((learner.params, values, learner.proto.known), lane)
        return None if mine is None else evaluate_one(*mine)

    def heldout(learner: Learner, lane: int):
        mine = layout.lane_local(learner.params, lane)
        return None if mine is None else heldout_one(mine)

    if layout.processes > 1:  # the host-made arguments as host values (Layout.host_args)
        act, update, sync_target, recycle = (_with_host_args(f, layout) for f in (act, update, sync_target, recycle))
        act_some = None if act_some is None else _with_host_args(act_some, layout)
    if act_some is not None:
        act = _act_dispatch(act, act_some)
    return Trainer(config=config, proto=proto, terms=proto.algo.terms, lanes=lanes, init=init, act=act, update=update,
                   sync_target=sync_target, recycle=recycle, evaluate=evaluate, heldout=heldout, layout=layout, place=layout.place)


def _act_dispatch(act_all: Callable, act_some: Callable) -> Callable:
    """``act``: ``act_all`` when every lane is active (``active``: the host-made mask the driver
    passes), else ``act_some``, which leaves the idle lanes' forward passes out."""
    def variant(learner, values, eps_frl, beta, active, limit) -> str:
        """Which program a call runs: 'all' or 'some' (a benchmark times each one's compile apart)."""
        return "all" if bool(np.all(np.asarray(active))) else "some"

    def act(learner, values, eps_frl, beta, active, limit):
        program = act_all if variant(learner, values, eps_frl, beta, active, limit) == "all" else act_some
        return program(learner, values, eps_frl, beta, active, limit)
    act.variant = variant
    act.programs = (act_all, act_some)  # (jitted: ``_cache_size()`` counts each one's compilations)
    act._cache_size = lambda: act_all._cache_size() + act_some._cache_size()
    return act


def _with_host_args(program, layout: DV.Layout) -> Callable:
    """``program(learner, *args)`` with ``args`` passed as host values (several processes)."""
    def call(learner, *args):
        return program(learner, *layout.host_args(args))
    return call


def stack_values(values: list[Values]) -> Values:
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *values)

