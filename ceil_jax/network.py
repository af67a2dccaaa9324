"""The learner's network (SPEC 6, 6b): the paper's CNN encoder on the grid planes; inventory and
the one-hot current intention concatenated after it; a 256 ReLU layer; a Q head over the 30
decisions and a success logit (the execution classifier).

SPEC 6b options: ``intention_input='early'`` also tiles the one-hot intention as 19 extra input
planes of the first convolution (16 + 19 = 35 input channels); ``norm='layer'`` puts a LayerNorm
before every ReLU (the six convolutions and the 256 layer after the concatenation);
``activation='leaky_relu'`` (issue 48) replaces every hidden ReLU by a leaky one (slope 0.01);
``success_head='detached'`` stops the success loss's gradient at the head's input.
``encoder`` (issue 48) gives the channels of every convolution in order: a 1x1, the stride-2 3x3
(10x10 to 4x4), any number of 3x3 'same' layers on the 4x4 map, and a last 1x1 whose channels
(x 16 cells) are the flattened features; ``PAPER_ENCODER`` (16, 32, 64, 96, 128, 64) is the
paper's network.

``kernels='fast'`` computes every convolution as one matrix product over its patches (the
shifted views of the input concatenated along channels; a 1x1 convolution a plain product) and
LayerNorm with its backward pass written out (``layer_norm``); ``kernels='flax'`` uses
``flax.linen.Conv`` (XLA's convolution) and ``flax.linen.LayerNorm``.  Both have the same
parameters under the same names (``Conv_k/kernel`` [kh, kw, in, out], ``Conv_k/bias``,
``LayerNorm_k/scale``, ``LayerNorm_k/bias``), so a checkpoint of one loads into the other, and
compute the same function to float32 rounding (tests/test_network.py).  On XLA:CPU the update
ran ~1.3x faster with 'fast' (``benchmarks/learning_throughput.py``, README "Performance")."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import linen as nn

from . import rules as R
from .concerns import LEAKY_SLOPE
from . import tasks as T
from . import world as W
from .decisions import N_DECISIONS



PAPER_ENCODER = (16, 32, 64, 96, 128, 64)  # conv channels of the paper's encoder (SPEC 6)
LN_EPS = 1e-6  # flax.linen.LayerNorm's default


@jax.custom_vjp
def layer_norm(x):
    """(x - mean) / sqrt(var + eps) over the last axis, with the closed-form backward pass
    dx = (g - mean(g) - y * mean(g * y)) / sqrt(var + eps), where y is the output: one pass
    over the activations instead of autodiff's several."""
    return _layer_norm_fwd(x)[0]


def _layer_norm_fwd(x):
    xc = x - jnp.mean(x, axis=-1, keepdims=True)
    r = jax.lax.rsqrt(jnp.mean(xc * xc, axis=-1, keepdims=True) + LN_EPS)
    y = xc * r
    return y, (y, r)


def _layer_norm_bwd(res, g):
    y, r = res
    return (r * (g - jnp.mean(g, axis=-1, keepdims=True) - y * jnp.mean(g * y, axis=-1, keepdims=True)),)


layer_norm.defvjp(_layer_norm_fwd, _layer_norm_bwd)


class FastLayerNorm(nn.Module):
    """LayerNorm over the last axis with ``flax.linen.LayerNorm``'s parameters (scale, bias)."""

    @nn.compact
    def __call__(self, x):
        scale = self.param("scale", nn.initializers.ones_init(), (x.shape[-1],))
        bias = self.param("bias", nn.initializers.zeros_init(), (x.shape[-1],))
        return layer_norm(x) * scale + bias


class PatchConv(nn.Module):
    """A convolution as a matrix product over its patches (NHWC; square kernel; 'SAME' or 'VALID'
    padding): the same parameters as ``flax.linen.Conv`` (kernel [k, k, in, out], bias [out])."""

    features: int
    kernel_size: tuple[int, int]
    strides: tuple[int, int] = (1, 1)
    padding: str = "SAME"
    kernel_init: object = nn.initializers.lecun_normal()

    @nn.compact
    def __call__(self, x):
        k, s = self.kernel_size[0], self.strides[0]
        cin = x.shape[-1]
        kernel = self.param("kernel", self.kernel_init, (k, k, cin, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        if k == 1 and s == 1:
            return x @ kernel.reshape(cin, self.features) + bias
        if self.padding == "SAME":
            lo = (k - 1) // 2
            x = jnp.pad(x, ((0, 0),) * (x.ndim - 3) + ((lo, k - 1 - lo), (lo, k - 1 - lo), (0, 0)))
        h = (x.shape[-3] - k) // s + 1
        w = (x.shape[-2] - k) // s + 1
        views = [x[..., i:i + s * (h - 1) + 1:s, j:j + s * (w - 1) + 1:s, :] for i in range(k) for j in range(k)]
        return jnp.concatenate(views, axis=-1) @ kernel.reshape(k * k * cin, self.features) + bias


class QNetwork(nn.Module):
    """(grid uint8 [B, 10, 10, 16], inventory uint8 [B, 19], intention int32 [B]) ->
    (q float32 [B, 30], success logit float32 [B]); with ``jcom='head'`` q is [B, 60], Q and then
    Q_com (``split_q``)."""

    success_bias: float = -3.0  # starts by predicting failure, so an untrained learner talks
    kernel_init: str = "lecun_normal"  # a name in config.KERNEL_INITS (the SPEC leaves it open)
    intention_input: str = "late"  # config.INTENTION_INPUTS: 'late' (paper) or 'early' (SPEC 6b)
    norm: str = "none"  # config.NORMS: 'none' (paper) or 'layer' (SPEC 6b)
    success_head: str = "shared"  # config.SUCCESS_HEADS: 'shared' (paper) or 'detached'
    kernels: str = "flax"  # config.KERNELS: 'flax' (flax.linen's layers) or 'fast' (PatchConv, FastLayerNorm)
    encoder: tuple[int, ...] = PAPER_ENCODER  # channels of the convolutions: 1x1, stride-2 3x3, 3x3 ..., 1x1
    jcom: str = "shared"  # config.JCOMS: 'head' adds Q_com over the 30 decisions (q's last 30 columns)
    activation: str = "relu"  # config.ACTIVATIONS: 'relu' (paper) or 'leaky_relu' (slope config.LEAKY_SLOPE)

    @nn.compact
    def __call__(self, grid, inventory, intention):
        ki = getattr(jax.nn.initializers, self.kernel_init)()
        fast = self.kernels == "fast"
        n_conv = len(self.encoder)
        conv_names = iter(f"Conv_{i}" for i in range(n_conv))
        norm_names = iter(f"LayerNorm_{i}" for i in range(n_conv + 1))
        conv = lambda *a, **kw: (PatchConv if fast else nn.Conv)(  # noqa: E731 (one parameter tree for both)
            *a, kernel_init=ki, name=next(conv_names), **kw)
        dense = functools.partial(nn.Dense, kernel_init=ki)

        def act(h):
            if self.norm == "layer":
                h = (FastLayerNorm if fast else nn.LayerNorm)(name=next(norm_names))(h)
            return nn.relu(h) if self.activation == "relu" else nn.leaky_relu(h, LEAKY_SLOPE)

        onehot = jax.nn.one_hot(intention, T.N_TASKS)
        x = grid.astype(jnp.float32)
        if self.intention_input == "early":
            x = jnp.concatenate([x, jnp.broadcast_to(onehot[..., None, None, :], x.shape[:-1] + (T.N_TASKS,))], axis=-1)
        first, stride, *middle, last = self.encoder
        x = act(conv(first, (1, 1))(x))
        x = act(conv(stride, (3, 3), strides=(2, 2), padding="VALID")(x))  # 10x10 -> 4x4
        for width in middle:
            x = act(conv(width, (3, 3), padding="SAME")(x))
        x = act(conv(last, (1, 1))(x))
        x = dense(256)(x.reshape(x.shape[:-3] + (-1,)))  # flatten 16 * last (1024) -> 256
        z = jnp.concatenate([x, inventory.astype(jnp.float32), onehot], axis=-1)
        z = act(dense(256)(z))
        q = dense(N_DECISIONS)(z)
        # 'detached': the success head reads the features without shaping them (no gradient of
        # its loss reaches the layers below it)
        zs = jax.lax.stop_gradient(z) if self.success_head == "detached" else z
        logit = dense(1, bias_init=nn.initializers.constant(self.success_bias))(zs)[..., 0]
        if self.jcom == "head":  # the communication objective's own values (trained by TD alone)
            q = jnp.concatenate([q, dense(N_DECISIONS, name="Dense_com")(z)], axis=-1)
        return q, logit


def for_config(config) -> QNetwork:
    """The network a ``Config`` asks for (its kernel_init, intention_input, norm, success_head, kernels,
    encoder)."""
    return QNetwork(kernel_init=config.kernel_init, intention_input=config.intention_input, norm=config.norm,
                    success_head=config.success_head, kernels=config.kernels, encoder=tuple(config.encoder),
                    jcom=config.jcom, activation=config.activation)


def split_q(q):
    """(Q [..., 30], Q_com [..., 30] or None) of a network's q output (``jcom='head'``: 60 columns)."""
    if q.shape[-1] == 2 * N_DECISIONS:
        return q[..., :N_DECISIONS], q[..., N_DECISIONS:]
    return q, None


def dummy_inputs(batch: int = 1):
    return (jnp.zeros((batch, R.SIZE, R.SIZE, W.N_PLANES), jnp.uint8), jnp.zeros((batch, R.N_ITEMS), jnp.uint8),
            jnp.zeros((batch,), jnp.int32))


def init_params(key, net: QNetwork | None = None):
    net = net or QNetwork()
    return net.init(key, *dummy_inputs())["params"]


def apply(params, grid, inventory, intention, net: QNetwork | None = None):
    return (net or QNetwork()).apply({"params": params}, grid, inventory, intention)


def encoder_alive(params, grid, inventory, intention, net: QNetwork | None = None):
    """How many of the encoder's last-layer channels (the final 1x1 conv, 64 in the paper's) are positive on at
    least one cell of at least one of these inputs (int32 scalar).  0 means a dead encoder: every
    ReLU of that layer is off, no gradient reaches the convolutions any more, and the Q-values no
    longer depend on the grid (what a large learning rate does to the margin loss without LayerNorm:
    docs/presets.md, SPEC 6b)."""
    net = net or QNetwork()
    _, st = net.apply({"params": params}, grid, inventory, intention, capture_intermediates=True)
    n = len(net.encoder) - 1  # the last conv
    layer = f"LayerNorm_{n}" if net.norm == "layer" else f"Conv_{n}"  # what enters the last conv's ReLU
    last = st["intermediates"][layer]["__call__"][0]  # [B, 4, 4, channels]
    return jnp.sum(jnp.any(last > 0, axis=(0, 1, 2)))


def planes_batch(cells, agent):
    """Observation planes uint8 [B, 10, 10, 16] from compact states (cells [B,10,10], agent [B,2])."""
    return jax.vmap(W.planes)(cells, agent)
