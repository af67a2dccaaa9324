"""ReDo (ceil_jax.recycle): dormant units found by their score and recycled (fresh incoming
weights, zero outgoing, Adam moments reset) on hand-made networks.  The driver's schedule of
recycles: tests/test_driver_schedule.py."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ceil_jax import Config
from ceil_jax import network as N
from ceil_jax import recycle as RC

ENC = (4, 6, 8, 5)  # a small encoder: 1x1, stride 2, one 3x3, the last 1x1


def _net(norm="none", jcom="shared"):
    return N.QNetwork(intention_input="early", norm=norm, kernels="fast", encoder=ENC, jcom=jcom)


def _batch(key, b=24):
    k1, k2, k3 = jax.random.split(key, 3)
    grid = jax.random.bernoulli(k1, 0.3, (b, 10, 10, 16)).astype(jnp.uint8)
    inv = jax.random.randint(k2, (b, 19), 0, 3).astype(jnp.uint8)
    intention = jax.random.randint(k3, (b,), 0, 19)
    return grid, inv, intention


def _params(net, kill: dict):
    """Fresh parameters with the units ``kill`` ({module: [units]}) silenced by a bias of -1e4
    (their pre-activations are negative on every input)."""
    p = jax.tree.map(np.array, N.init_params(jax.random.PRNGKey(3), net))
    for module, units in kill.items():
        p[module]["bias"][units] = -1e4
    return jax.tree.map(jnp.asarray, p)


def _adam_state(params):
    """Adam's state after one step on a random gradient: every moment non-zero."""
    adam = optax.scale_by_adam()
    grads = jax.tree.map(lambda x: jax.random.normal(jax.random.PRNGKey(9), x.shape), params)
    _, state = adam.update(grads, adam.init(params))
    return state


def test_scores_by_hand():
    act = jnp.array([[1.0, 0.0, 3.0], [1.0, 0.0, 1.0]])  # unit means 1, 0, 2; layer mean 1
    np.testing.assert_allclose(RC.scores(act), [1.0, 0.0, 2.0])
    np.testing.assert_allclose(RC.scores(jnp.zeros((4, 2, 2, 3))), [0.0, 0.0, 0.0])  # a silent layer: all dormant
    d = RC.dormant({"x": act}, 0.5)["x"]
    assert d.tolist() == [False, True, False]


def test_the_layers_of_the_network():
    lays = RC.layers(_net(norm="layer", jcom="head"))
    assert [lay.name for lay in lays] == ["Conv_0", "Conv_1", "Conv_2", "Conv_3", "Dense_1"]
    assert [lay.pre for lay in lays] == [f"LayerNorm_{k}" for k in range(5)]
    assert lays[3].out == (("Dense_0", "cells"),)
    assert lays[4].out == (("Dense_2", "in"), ("Dense_3", "in"), ("Dense_com", "in"))
    assert RC.layers(_net())[0].pre == "Conv_0" and RC.layers(_net())[0].norm is None


def _found(net, params, batch, threshold=0.0):
    dead = RC.dormant(RC.activations(net, params, *batch), threshold)
    return {name: set(np.flatnonzero(np.asarray(d)).tolist()) for name, d in dead.items()}


def test_silenced_units_are_dormant_at_threshold_0_and_nothing_else_is():
    net, batch = _net(), _batch(jax.random.PRNGKey(0))
    natural = _found(net, _params(net, {}), batch)  # (a fresh network has silent units of its own: Dense_1's)
    assert not natural["Conv_1"] | natural["Conv_3"] and not {7, 100} & natural["Dense_1"]
    # in the last hidden layer nothing below it changes
    found = _found(net, _params(net, {"Dense_1": [7, 100]}), batch)
    assert found == natural | {"Dense_1": natural["Dense_1"] | {7, 100}}
    # in the encoder: the silenced channels, and the layers below them as they were
    found = _found(net, _params(net, {"Conv_1": [2], "Conv_3": [1]}), batch)
    assert (found["Conv_0"], found["Conv_1"], found["Conv_3"]) == (natural["Conv_0"], {2}, {1})


def test_recycling_sets_exactly_the_units_entries_and_keeps_the_output():
    net = _net()
    params = _params(net, {"Conv_1": [2], "Conv_3": [1], "Dense_1": [7]})
    opt = _adam_state(params)
    batch = _batch(jax.random.PRNGKey(0))
    dead = _found(net, params, batch)
    assert {2} == dead["Conv_1"] and {1} == dead["Conv_3"] and 7 in dead["Dense_1"]
    new, new_opt, counts = RC.recycle_lane(net, params, opt, *batch, 0.0, jax.random.PRNGKey(5))
    assert counts.tolist() == [len(dead[lay.name]) for lay in RC.layers(net)]
    # the network's output on the batch is unchanged (no LayerNorm: the fresh units reach nothing)
    for a, b in zip(N.apply(params, *batch, net), N.apply(new, *batch, net)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
    p, q = jax.tree.map(np.asarray, params), jax.tree.map(np.asarray, new)
    # incoming: the unit's kernel column drawn afresh, its bias 0; every other column unchanged
    assert not np.allclose(q["Conv_1"]["kernel"][..., 2], p["Conv_1"]["kernel"][..., 2])
    np.testing.assert_array_equal(np.delete(q["Conv_1"]["kernel"], 2, -1), np.delete(p["Conv_1"]["kernel"], 2, -1))
    assert q["Conv_1"]["bias"][2] == 0 and q["Dense_1"]["bias"][7] == 0 and q["Conv_3"]["bias"][1] == 0
    assert abs(q["Conv_1"]["kernel"][..., 2].std() - p["Conv_1"]["kernel"].std()) < 0.5 * p["Conv_1"]["kernel"].std()
    # outgoing: the next conv's input channel, the last conv's 16 cells of Dense_0, the heads' rows
    assert (q["Conv_2"]["kernel"][:, :, 2, :] == 0).all()
    np.testing.assert_array_equal(np.delete(q["Conv_2"]["kernel"], 2, 2), np.delete(p["Conv_2"]["kernel"], 2, 2))
    rows = np.arange(16) * ENC[-1] + 1  # Dense_0's rows of channel 1 of the last conv, cell-major
    assert (q["Dense_0"]["kernel"][rows] == 0).all()
    np.testing.assert_array_equal(np.delete(q["Dense_0"]["kernel"], rows, 0), np.delete(p["Dense_0"]["kernel"], rows, 0))
    assert (q["Dense_2"]["kernel"][7] == 0).all() and (q["Dense_3"]["kernel"][7] == 0).all()
    for module in ("Conv_0", "Dense_2", "Dense_3"):  # untouched biases and layers
        np.testing.assert_array_equal(q[module]["bias"], p[module]["bias"])
    np.testing.assert_array_equal(q["Conv_0"]["kernel"], p["Conv_0"]["kernel"])
    # Adam's moments: 0 exactly where an entry was set, unchanged elsewhere
    changed = jax.tree.map(lambda a, b: np.asarray(a != b), params, new)
    for moment in ("mu", "nu"):
        before, after = (jax.tree.map(np.asarray, getattr(s, moment)) for s in (opt, new_opt))
        for module in p:
            for leaf in p[module]:
                b, a = before[module][leaf], after[module][leaf]
                assert (a[changed[module][leaf]] == 0).all()
                reset = a != b
                assert (b[reset] != 0).all() and (a[reset] == 0).all()
    assert int(new_opt.count) == int(opt.count)


def test_a_layernorm_unit_gets_scale_1_and_bias_0_and_the_chain_state_is_reset():
    net = _net(norm="layer")
    p = jax.tree.map(np.array, N.init_params(jax.random.PRNGKey(3), net))
    p["LayerNorm_1"]["scale"][3] = 0.0
    p["LayerNorm_1"]["bias"][3] = -1.0  # relu(0 * x - 1) = 0 everywhere
    params = jax.tree.map(jnp.asarray, p)
    chain = optax.chain(optax.clip_by_global_norm(1.0), optax.scale_by_adam())
    grads = jax.tree.map(jnp.ones_like, params)
    _, opt = chain.update(grads, chain.init(params))
    new, new_opt, counts = RC.recycle_lane(net, params, opt, *_batch(jax.random.PRNGKey(1)), 0.0,
                                           jax.random.PRNGKey(2))
    assert counts.tolist()[:4] == [0, 1, 0, 0]  # (Dense_1 has silent units of its own on random inputs)
    assert float(new["LayerNorm_1"]["scale"][3]) == 1.0 and float(new["LayerNorm_1"]["bias"][3]) == 0.0
    assert float(new_opt[1].mu["LayerNorm_1"]["scale"][3]) == 0.0 and float(new_opt[1].nu["Conv_2"]["kernel"][0, 0, 3, 0]) == 0.0
    assert float(new_opt[1].mu["LayerNorm_1"]["scale"][2]) != 0.0  # a live unit's moments stay
    # the recycled unit is alive again on the same batch
    assert not RC.dormant(RC.activations(net, new, *_batch(jax.random.PRNGKey(1))), 0.0)["Conv_1"][3]


def test_no_dormant_unit_leaves_everything_as_it_is():
    net = _net(jcom="head")
    params = _params(net, {})
    opt = _adam_state(params)
    none = {lay.name: jnp.zeros(params[lay.name]["bias"].shape, bool) for lay in RC.layers(net)}
    new, mask = RC.recycle_params(net, params, none, jax.random.PRNGKey(5))
    assert not any(bool(m.any()) for m in jax.tree.leaves(mask))
    for a, b in zip(jax.tree.leaves((params, opt)), jax.tree.leaves((new, RC.reset_moments(opt, mask)))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_redo_fields_are_refused_when_bad():
    for bad, msg in ((dict(redo_every=-1), "redo_every must be an integer >= 0"),
                     (dict(redo_every=2.5), "redo_every must be an integer >= 0"),
                     (dict(redo_threshold=1.0), r"redo_threshold must lie in \[0, 1\)"),
                     (dict(redo_threshold=-0.1), r"redo_threshold must lie in \[0, 1\)")):
        with pytest.raises(ValueError, match=msg):
            Config(**bad)
