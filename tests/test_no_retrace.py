"""reset, step, observe, valid_chain, solve and the protocol's micro_step compile once: new keys,
tasks, states, Values and LayoutParams of the same shapes reuse the compiled program
(chex.assert_max_traces)."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import oracle as O
from ceil_jax import protocol as P
from ceil_jax import tasks as T
from ceil_jax import world as W
from ceil_jax.config import Config
from hand_built import pork_world, stack, state, tree_world

ND, BAKE_PORK, GET_WOOD = P.N_DECISIONS, T.index("bake_pork"), T.index("get_wood")
VALUES = Config(preset="paper").values()


def test_world_and_oracle_do_not_retrace():
    chex.clear_trace_counter()
    reset = jax.jit(chex.assert_max_traces(W.reset, n=1))
    step = jax.jit(chex.assert_max_traces(W.step, n=1))
    observe = jax.jit(chex.assert_max_traces(W.observe, n=1))
    chain = jax.jit(chex.assert_max_traces(O.valid_chain, n=1))
    solve = jax.jit(chex.assert_max_traces(O.solve, n=1))
    vreset = jax.jit(jax.vmap(chex.assert_max_traces(lambda k, t, p: W.reset(k, t, p), n=1), in_axes=(0, 0, None)))
    for i, params in enumerate([W.LayoutParams.train(), W.LayoutParams.shifted(), W.LayoutParams.eval()] * 2):
        key = jax.random.PRNGKey(i)
        s = reset(key, jnp.int32(9 + i % 3), params)
        s = step(s, jnp.int32(i % 9))
        observe(s).grid.block_until_ready()
        chain(s, jnp.int32(i), jnp.int32(0))[0].block_until_ready()
        solve(key, jnp.int32(9), params, jnp.int32(300))[1].block_until_ready()
        vreset(jax.random.split(key, 4), jnp.arange(4, dtype=jnp.int32) + i, params).cells.block_until_ready()


def test_a_retrace_would_be_caught():
    """The guard fails on a changed shape, so the test above can fail."""
    chex.clear_trace_counter()
    step = jax.jit(chex.assert_max_traces(W.step, n=1))
    s = W.reset(jax.random.PRNGKey(0), 9, W.LayoutParams.train())
    step(s, jnp.int32(0))
    try:
        step(s, jnp.zeros(2, jnp.int32))
    except AssertionError:
        return
    raise AssertionError("assert_max_traces did not catch a retrace")


RETRACE_CFG = Config(algo="ceil", teacher="performance", n_worlds=3, bank_size=2)


def test_micro_step_does_not_retrace():
    proto = P.make(RETRACE_CFG)
    chex.clear_trace_counter()
    step = jax.jit(chex.assert_max_traces(proto.micro_step, n=1))
    n = RETRACE_CFG.n_worlds
    s = state(proto, stack([tree_world(), pork_world(), tree_world()]))
    for i in range(6):
        values = Config(preset="paper").values(cost_correct=0.01 * (i + 1), cost_evaluate=0.1 + i)
        u = jnp.asarray(np.random.default_rng(i).integers(0, ND, n), jnp.int32)
        s, _ = step(s, u, jnp.asarray([i % 2 == 0] * n), jax.random.PRNGKey(i), values)
        if i == 2:  # a new hand-built state of the same shapes is the same program
            s = state(proto, stack([pork_world()] * n), rho=np.full(T.N_TASKS, 0.5),
                       stack=[(BAKE_PORK, 0), (GET_WOOD, 0)])
    # and the guard does catch a changed signature
    with pytest.raises(AssertionError, match="traced > 1"):
        step(s, jnp.zeros(n, jnp.int16), jnp.zeros(n, bool), jax.random.PRNGKey(6), VALUES)


def test_protocols_and_trainers_share_the_layout_and_network_init_programs():
    """A new configuration compiles only its own programs: the layout generator
    (world.make_banks, world.resets) and the network's initialisation (training._net_init) are
    one program per shape, shared by the protocols and trainers of other algorithms, teachers,
    tasks and layout distributions (sizes no other test uses: 3 worlds, a bank of 5)."""
    from ceil_jax import network as N
    from ceil_jax import training as TR

    tiny = dict(n_worlds=3, bank_size=5, chunk=4, batch_size=8, replay_capacity=64)
    configs = [Config(algo="ceil", **tiny), Config(algo="ceil", teacher="performance", task="bake_beef", **tiny),
               Config(algo="hil", teacher="language", task="smelt_silver", **tiny)]
    sizes = []
    for i, cfg in enumerate(configs[1:]):
        s = P.make(cfg).init(jax.random.PRNGKey(i))
        assert s.conv.world.cells.shape == (3, 10, 10) and s.bank.cells.shape == (5, 10, 10)
        assert int(s.conv.world.task[0]) == cfg.task_id  # the traced task reaches the layouts
        sizes.append(W.make_banks._cache_size())
    assert sizes[1] == sizes[0]  # the first protocol compiled them; the other reuses them
    # trainers of two lanes: the two ceil configurations' presets give one network, whose init
    # and the layouts compile once (the layouts' programs for two lanes are new ones)
    net = N.for_config(configs[0])
    assert N.for_config(configs[1]) == net
    counts = []
    for cfg in configs[:2]:
        learner = TR.make_train(cfg, 2).init(jax.random.split(jax.random.PRNGKey(0), 2))
        assert learner.proto.bank.cells.shape == (2, 5, 10, 10)
        p, t = jax.tree.leaves(learner.params)[0], jax.tree.leaves(learner.target)[0]
        assert p.unsafe_buffer_pointer() != t.unsafe_buffer_pointer()  # the target is a copy: act donates both
        counts.append((W.make_banks._cache_size(), TR._net_init(net)._cache_size()))
    assert counts[1] == counts[0]
    # the evaluation layouts: one program for every task and layout distribution
    keys = jax.random.split(jax.random.PRNGKey(1), 7)
    W.resets(keys, T.index("bake_pork"), W.LayoutParams.train())
    n = W.resets._cache_size()
    for task, params in (("bake_beef", W.LayoutParams.train()), ("smelt_silver", W.LayoutParams.shifted())):
        assert int(W.resets(keys, T.index(task), params).task[0]) == T.index(task)
    assert W.resets._cache_size() == n
