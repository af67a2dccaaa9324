"""Lanes over devices (ceil_jax.devices, Config.devices): the mesh's rules by hand, the errors, and
that a lane's training does not depend on the device count: the same tiny runs over 1, 2 and 4
forced host devices (one subprocess: the count is fixed when JAX starts), and a checkpoint
written and restored on 2 devices."""
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from ceil_jax import Config
from ceil_jax import devices as DV

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.mark.parametrize("lanes,batch,devices,expect", [
    (4, 192, 1, (1, 1)), (4, 192, 2, (2, 1)), (4, 192, 4, (4, 1)), (1, 192, 2, (1, 2)), (1, 192, 4, (1, 4)),
    (3, 192, 2, (1, 2)), (2, 192, 4, (2, 2)), (6, 16, 4, (2, 2)), (1, 15, 2, (1, 1)), (1, 6, 4, (1, 2)),
    (4, 16, 3, (1, 1)), (1, 16, 3, (1, 1)), (1, 24, 3, (1, 3)),
])
def test_split_by_hand(lanes, batch, devices, expect):
    groups, splits = DV.split(lanes, batch, devices)
    assert (groups, splits) == expect
    assert lanes % groups == 0 and batch % splits == 0 and groups * splits <= devices


def test_more_devices_than_the_process_has_is_refused_before_any_compile():
    n = len(jax.local_devices())
    with pytest.raises(ValueError, match=rf"devices={n + 1} but this process has {n} local device.*allowed: 1-{n}"):
        DV.Layout(2, 16, n + 1)
    with pytest.raises(ValueError, match="devices must be a positive integer or None"):
        Config(devices=0)


def test_host_device_variable_is_checked(monkeypatch):
    monkeypatch.setenv(DV.ENV, "two")
    with pytest.raises(ValueError, match="CEIL_JAX_HOST_DEVICES must be a positive integer"):
        DV.host_devices_wanted()
    monkeypatch.setenv(DV.ENV, "3")
    assert DV.host_devices_wanted() == 3


def device_runs(tmp_path, specs):  # noqa: D401
    """The runs of ``specs`` (tests/device_run.py) in one process with 4 host devices."""
    out = tmp_path / "runs.npz"
    # the product's fusion emitters (tests/conftest.py turns them off for compile time): this
    # test's tolerance is measured for the rounding of the product's code generation
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                     if not f.startswith("--xla_cpu_use_fusion_emitters"))
    env = dict(os.environ, **{DV.ENV: "4", "XLA_FLAGS": flags})
    proc = subprocess.run([sys.executable, os.path.join(HERE, "device_run.py"), str(out), *specs], env=env,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(out) as f:
        runs = dict(f)
    return {spec: {k[len(spec) + 1:]: v for k, v in runs.items() if k.startswith(spec + "/")} for spec in specs}


# Each device count is its own compiled program (4 lanes in one device's program, or 2, or 1;
# a batch summed whole or in slices), so XLA may order the same float32 arithmetic differently.
# Adam divides each step by the root of its running squared gradient, so a rounding difference
# in a rarely-used weight's tiny gradient moves it by up to ~1e-6 after a few steps at lr 1e-3:
# parameters are compared to 2e-5 absolute (2% of one Adam step), decisions and counters exactly.
ATOL = 2e-5


def _same_training(a, b, what, strict=True):
    """The same decisions and counters; parameters within ATOL (``strict``), or, for two
    formulations of the network (kernels), within ATOL but for at most 1e-5 of them, none
    further than 1e-3 apart: where a weight's gradient is ~0, Adam's step m / sqrt(v) takes the
    sign of the rounding noise, so such a weight can move by up to lr (1e-3) per step either way
    (measured: 2 of 524,288 weights of one layer, 1e-4 apart)."""
    assert a["updates"].min() > 0, "no update was made: the comparison would be moot"
    for k in ("requests", "episodes", "replay_size", "updates"):
        np.testing.assert_array_equal(b[k], a[k], err_msg=f"{what}: {k}")
    params = [k for k in a if k.startswith("params/")]
    assert len(params) == 34  # 6 convolutions, 7 LayerNorms, 4 dense layers: a kernel (scale) and a bias each
    far, total = 0, 0
    for k in params:
        if strict:
            np.testing.assert_allclose(b[k], a[k], rtol=0, atol=ATOL, err_msg=f"{what}: {k}")
        else:
            diff = np.abs(b[k] - a[k])
            assert diff.max() <= 1e-3, (what, k, diff.max())
            far, total = far + int((diff > ATOL).sum()), total + diff.size
    assert far <= 1e-5 * total, (what, far, total)


def test_two_lanes_over_four_devices_train_as_on_one(tmp_path):
    """2 lanes over 4 devices: 2 lane groups, each splitting its update batch over 2 devices (the
    gradients summed); a checkpoint written and restored on that mesh continues exactly; and
    kernels='flax' (XLA's convolution and flax's LayerNorm, every record through the whole
    network) trains as 'fast' does (patch products, the written-out LayerNorm gradient, the
    target pass on transitions only, no backward pass of outcome records through the shared
    layers)."""
    runs = device_runs(tmp_path, ["2x1", "2x4", "resume-2x4", "2x1-flax"])
    _same_training(runs["2x1"], runs["2x4"], "2 lanes on 4 devices")
    _same_training(runs["2x1-flax"], runs["2x1"], "kernels fast against flax", strict=False)
    for k, v in runs["2x4"].items():
        np.testing.assert_array_equal(runs["resume-2x4"][k], v, err_msg=f"resumed: {k}")


@pytest.mark.slow
def test_lanes_and_batches_over_1_2_4_devices_train_the_same(tmp_path):
    """4 lanes over 1, 2, 4 devices (lane groups only); 1 lane over 1, 2, 4 (batch splits only)."""
    runs = device_runs(tmp_path, ["4x1", "4x2", "4x4", "1x1", "1x2", "1x4"])
    for lanes in (4, 1):
        for d in (2, 4):
            _same_training(runs[f"{lanes}x1"], runs[f"{lanes}x{d}"], f"{lanes} lanes on {d} devices")
