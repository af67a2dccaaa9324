"""The Q-network's shapes and the dead-encoder diagnostic (network.encoder_alive)."""
import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import network as N
from ceil_jax import tasks as T
from ceil_jax import world as W


def _inputs(n=6):
    states = W.make_bank(jax.random.PRNGKey(3), T.index("bake_pork"), W.layout_params("train"), n)
    grid = N.planes_batch(states.cells, states.agent)
    return grid, states.inventory, jnp.full((n,), T.index("get_wood"), jnp.int32)


def _with_last_conv(params, kernel_scale, bias):
    p = jax.tree.map(lambda x: x, params)
    p["Conv_5"] = {"kernel": params["Conv_5"]["kernel"] * kernel_scale, "bias": jnp.asarray(bias, jnp.float32)}
    return p


def test_shapes_and_parameter_count():
    params = N.init_params(jax.random.PRNGKey(0))
    q, logit = N.apply(params, *_inputs())
    assert q.shape == (6, N.N_DECISIONS) and logit.shape == (6,)
    assert sum(x.size for x in jax.tree.leaves(params)) == 543_663
    np.testing.assert_allclose(np.asarray(logit), -3.0, atol=1.0)  # the success head starts at "fail"


def test_encoder_alive_counts_channels_by_hand():
    params = N.init_params(jax.random.PRNGKey(0))
    grid, inv, intent = _inputs()
    alive0 = int(N.encoder_alive(params, grid, inv, intent))
    assert 0 < alive0 <= 64
    # zero kernel: the layer's output is its bias everywhere, so exactly the positive biases live
    bias = np.full(64, -1.0)
    bias[[0, 5, 17, 63]] = 0.5
    assert int(N.encoder_alive(_with_last_conv(params, 0.0, bias), grid, inv, intent)) == 4
    # a bias far below any pre-activation kills every channel
    assert int(N.encoder_alive(_with_last_conv(params, 1.0, np.full(64, -1e4)), grid, inv, intent)) == 0


def test_a_dead_encoder_makes_q_blind_to_the_grid():
    params = N.init_params(jax.random.PRNGKey(1))
    grid, inv, intent = _inputs()
    other = jnp.roll(grid, 1, axis=0)  # every record sees another layout
    q_live = np.asarray(N.apply(params, grid, inv, intent)[0])
    assert not np.allclose(q_live, np.asarray(N.apply(params, other, inv, intent)[0]))
    dead = _with_last_conv(params, 1.0, np.full(64, -1e4))
    np.testing.assert_array_equal(np.asarray(N.apply(dead, grid, inv, intent)[0]),
                                  np.asarray(N.apply(dead, other, inv, intent)[0]))
