"""The Q-network's shapes and the dead-encoder diagnostic (network.encoder_alive)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import network as N
from ceil_jax.config import Config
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


def test_a_leaky_activation_keeps_a_gradient_through_a_silenced_layer():
    """activation='leaky_relu': with the last convolution's bias far below every pre-activation
    (every ReLU there off), a ReLU network's Q has no gradient left for the first convolution and
    does not depend on the grid; the leaky one's has (slope 0.01 below 0) and does; with a live
    encoder the two compute x and max(x, 0.01 x) of the same parameters."""
    grid, inv, intent = _inputs()
    params = N.init_params(jax.random.PRNGKey(1))
    dead = _with_last_conv(params, 1.0, np.full(64, -30.0))
    other = jnp.roll(grid, 1, axis=0)
    for act, blind in (("relu", True), ("leaky_relu", False)):
        net = N.QNetwork(activation=act)
        g = jax.grad(lambda p: N.apply(p, grid, inv, intent, net)[0].sum())(dead)
        assert (float(jnp.abs(g["Conv_0"]["kernel"]).sum()) == 0.0) == blind, act
        same = np.array_equal(np.asarray(N.apply(dead, grid, inv, intent, net)[0]),
                              np.asarray(N.apply(dead, other, inv, intent, net)[0]))
        assert same == blind, act
    _, st = N.QNetwork(activation="leaky_relu").apply({"params": params}, grid, inv, intent,
                                                       capture_intermediates=True)
    pre = np.asarray(st["intermediates"]["Conv_0"]["__call__"][0])
    _, st_r = N.QNetwork().apply({"params": params}, grid, inv, intent, capture_intermediates=True)
    np.testing.assert_allclose(pre, np.asarray(st_r["intermediates"]["Conv_0"]["__call__"][0]))  # same first layer
    with pytest.raises(ValueError, match="activation 'tanh'.*relu, leaky_relu"):
        Config(activation="tanh")


def test_early_intention_input_widens_the_first_convolution_and_reaches_it():
    """intention_input='early' tiles the one-hot intention as 19 extra planes of the first
    convolution (16 + 19 input channels); 'late' (the paper) leaves its input at the 16 planes.
    With early input the first layer's output depends on the intention; with late input it
    cannot."""
    grid, inv, intent = _inputs()
    other = jnp.full_like(intent, T.index("get_stone"))
    for mode, channels in (("late", W.N_PLANES), ("early", W.N_PLANES + T.N_TASKS)):
        net = N.QNetwork(intention_input=mode)
        params = N.init_params(jax.random.PRNGKey(0), net)
        assert params["Conv_0"]["kernel"].shape == (1, 1, channels, 16)
        q, logit = N.apply(params, grid, inv, intent, net)
        assert q.shape == (6, N.N_DECISIONS) and logit.shape == (6,)

        def first(i, params=params, net=net):
            _, st = net.apply({"params": params}, grid, inv, i, capture_intermediates=True)
            return np.asarray(st["intermediates"]["Conv_0"]["__call__"][0])

        assert np.array_equal(first(intent), first(other)) == (mode == "late")


def test_layer_norm_sits_before_every_relu():
    """norm='layer': seven LayerNorms (six convolutions and the 256 layer after the concatenation),
    each normalising its layer's output over the features; the flatten 1024 -> 256 projection and
    the heads have none.  Parameters: the paper's 543,663 plus 2 x (16+32+64+96+128+64+256)."""
    net = N.QNetwork(norm="layer")
    params = N.init_params(jax.random.PRNGKey(0), net)
    norms = sorted(k for k in params if k.startswith("LayerNorm"))
    assert norms == [f"LayerNorm_{i}" for i in range(7)]
    widths = [16, 32, 64, 96, 128, 64, 256]
    assert [params[k]["scale"].shape[0] for k in norms] == widths
    assert sum(x.size for x in jax.tree.leaves(params)) == 543_663 + 2 * sum(widths)
    grid, inv, intent = _inputs()
    _, st = net.apply({"params": params}, grid, inv, intent, capture_intermediates=True)
    inter = st["intermediates"]
    for i, conv in enumerate(["Conv_0", "Conv_1", "Conv_2", "Conv_3", "Conv_4", "Conv_5", "Dense_1"]):
        pre = np.asarray(inter[conv]["__call__"][0])
        normed = np.asarray(inter[f"LayerNorm_{i}"]["__call__"][0])
        assert normed.shape == pre.shape
        # the LayerNorm's input is that layer's output: normalising it by hand gives its output
        mu, var = pre.mean(-1, keepdims=True), pre.var(-1, keepdims=True)
        np.testing.assert_allclose(normed, (pre - mu) / np.sqrt(var + 1e-6), atol=2e-3)


def test_a_detached_success_head_trains_itself_only():
    """success_head='detached': the success logit's gradient reaches its own Dense layer and no
    other parameter; 'shared' (SPEC 6) reaches the encoder too.  The Q-values are the same."""
    grid, inv, it = N.dummy_inputs(4)
    grid = grid.at[:, 2, 3, 0].set(1).at[:, 5, 5, 3].set(1)
    params = N.init_params(jax.random.PRNGKey(0), N.QNetwork(norm="layer"))
    for head, reaches_encoder in (("shared", True), ("detached", False)):
        net = N.QNetwork(norm="layer", success_head=head)
        g = jax.jit(jax.grad(lambda p: net.apply({"params": p}, grid, inv, it)[1].sum()))(params)  # one compile
        norms = {k: float(sum(jnp.abs(x).sum() for x in jax.tree.leaves(v))) for k, v in g.items()}
        head_layer = max(k for k in norms if k.startswith("Dense_"))  # the last Dense: the success head
        assert norms[head_layer] > 0
        assert (norms["Conv_0"] > 0) == reaches_encoder and (norms["Dense_1"] > 0) == reaches_encoder
    q_shared = N.QNetwork(norm="layer").apply({"params": params}, grid, inv, it)[0]
    q_det = N.QNetwork(norm="layer", success_head="detached").apply({"params": params}, grid, inv, it)[0]
    np.testing.assert_array_equal(np.asarray(q_shared), np.asarray(q_det))


def test_fast_kernels_compute_flax_layers_function_with_the_same_parameters():
    """kernels='fast' (patch matrix products, LayerNorm with its written-out gradient) and 'flax'
    (flax.linen.Conv / LayerNorm): one parameter tree, and the same outputs and gradients to
    float32 rounding, for every network variant that changes the layers they touch."""
    grid, inv, intent = _inputs(8)
    for norm, early in (("layer", "early"), ("none", "late")):  # the default preset's and the paper's
        if True:
            fast = N.QNetwork(norm=norm, intention_input=early, kernels="fast")
            flax_ = N.QNetwork(norm=norm, intention_input=early, kernels="flax")
            params = flax_.init(jax.random.PRNGKey(1), grid[:1], inv[:1], intent[:1])["params"]
            params_fast = jax.eval_shape(lambda: fast.init(jax.random.PRNGKey(1), grid[:1], inv[:1], intent[:1]))["params"]
            assert jax.tree.structure(params) == jax.tree.structure(params_fast)
            assert all(a.shape == b.shape for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(params_fast)))
            # random biases and LayerNorm scales too, so that every parameter matters
            leaves, tree = jax.tree.flatten(params)
            keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
            params = jax.tree.unflatten(tree, [x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
            apply = jax.jit(lambda p, net: net.apply({"params": p}, grid, inv, intent), static_argnums=1)
            out_fast, out_flax = apply(params, fast), apply(params, flax_)
            for a, b in zip(out_fast, out_flax):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-4)

            def loss(p, net):
                q, s = net.apply({"params": p}, grid, inv, intent)
                return jnp.sum(jnp.tanh(q) * jnp.arange(q.shape[-1])) + jnp.sum(s ** 2)

            grad = jax.jit(jax.grad(loss), static_argnums=1)
            g_fast, g_flax = grad(params, fast), grad(params, flax_)
            for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(g_fast)[0], jax.tree.leaves(g_flax)):
                scale = float(jnp.max(jnp.abs(b))) + 1e-6
                np.testing.assert_allclose(np.asarray(a) / scale, np.asarray(b) / scale, atol=1e-4,
                                           err_msg=f"{norm}/{early}: {jax.tree_util.keystr(path)}")


def test_patch_convolution_by_hand():
    """PatchConv on a hand-computable case: a 3x3 'SAME' kernel that sums each cell's neighbours
    (itself excluded) of a one-channel 4x4 image, and the stride-2 'VALID' 3x3 sum of a 10x10."""
    x = jnp.arange(16, dtype=jnp.float32).reshape(1, 4, 4, 1)
    kernel = jnp.ones((3, 3, 1, 1)).at[1, 1].set(0.0)
    conv = N.PatchConv(1, (3, 3))
    y = conv.apply({"params": {"kernel": kernel, "bias": jnp.zeros(1)}}, x)[0, :, :, 0]
    img = np.pad(np.arange(16.0).reshape(4, 4), 1)
    expect = np.array([[img[i:i + 3, j:j + 3].sum() - img[i + 1, j + 1] for j in range(4)] for i in range(4)])
    np.testing.assert_array_equal(np.asarray(y), expect)
    x = jnp.arange(100, dtype=jnp.float32).reshape(1, 10, 10, 1)
    conv = N.PatchConv(1, (3, 3), strides=(2, 2), padding="VALID")
    y = conv.apply({"params": {"kernel": jnp.ones((3, 3, 1, 1)), "bias": jnp.ones(1)}}, x)[0, :, :, 0]
    img = np.arange(100.0).reshape(10, 10)
    expect = np.array([[img[2 * i:2 * i + 3, 2 * j:2 * j + 3].sum() + 1 for j in range(4)] for i in range(4)])
    np.testing.assert_array_equal(np.asarray(y), expect)
