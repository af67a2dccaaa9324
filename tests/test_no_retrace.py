"""reset, step, observe, valid_chain and solve compile once: new keys, tasks, states and
LayoutParams of the same shapes reuse the compiled program (chex.assert_max_traces)."""
import chex
import jax
import jax.numpy as jnp

from ceil_jax import oracle as O
from ceil_jax import world as W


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
