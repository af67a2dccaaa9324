"""The compiled test-time programs of one lane's parameters: ``evaluation_config`` (what they
depend on) and ``programs`` (evaluation.py's evaluator run with the network's greedy policy, and
the held-out accuracy on heldout.py's expert-labelled states), compiled once per process for each
evaluation_config.  The trainer (``training``) builds its ``evaluate`` and ``heldout`` from them;
both are importable from there too (``training.evaluation_config``, ``training._evaluation``),
where they were before issue 47's split."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import conversation as CV
from . import evaluation as EV
from . import heldout as HO
from . import losses as L
from . import network as N
from . import protocol as P
from . import world as W
from .config import Config, Values
from .decisions import NOT_DO
from .learner import choose


def evaluation_config(config: Config) -> Config:
    """``config`` reduced to what test-time evaluation and the held-out accuracy depend on: its
    protocol, network and evaluation sub-configurations (the others at their defaults).  Trainers
    whose configurations agree there share one compiled evaluator."""
    return Config(protocol=config.protocol, network=config.network, evaluation=config.evaluation)


@functools.lru_cache(maxsize=16)
def programs(config: Config):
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
        q, q_com = N.split_q(q)
        ch = choose(q, logit, legal, values, jnp.zeros(q.shape[0]), key, rule=config.do_rule, greedy=True, q_com=q_com)
        if not algo.terms.success:  # no classifier to calibrate
            return ch.u, ch.gate
        return ch.u, ch.gate, jax.nn.sigmoid(logit)

    evaluator = EV.make_evaluator(proto, greedy_policy, config.eval_layouts)
    eval_keys = EV.eval_keys(config.eval_seed, config.eval_layouts)

    def evaluate(params, values: Values, known) -> EV.Evaluation:
        return evaluator((params, values), known, eval_keys, jax.random.PRNGKey(config.eval_seed))

    heldout_set = []  # built on first use: (cells, agent, inventory, intention, legal, correct, nav)

    @jax.jit
    def heldout_accuracy(params, cells, agent, inventory, intention, legal, correct, nav):
        q, _ = net.apply({"params": params}, jax.vmap(W.planes)(cells, agent), inventory, intention)
        q = N.split_q(q)[0]
        choice = jnp.argmax(jnp.where(legal & NOT_DO, q, -jnp.inf), axis=-1)
        hit = jnp.take_along_axis(correct, choice[:, None], axis=1)[:, 0]
        return L.masked_mean(hit.astype(jnp.float32), nav), L.masked_mean(hit.astype(jnp.float32), ~nav)

    def heldout(params):
        if not heldout_set:
            heldout_set.extend(HO.expert_states(proto, config.heldout_states, config.eval_seed))
        return tuple(float(x) for x in heldout_accuracy(params, *heldout_set))

    return evaluate, heldout
