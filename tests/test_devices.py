"""Lanes over devices (ceil_jax.devices, Config.devices): the mesh's rules by hand, the errors, and
that a lane's training does not depend on the device count: the same tiny runs over 1, 2 and 4
forced host devices (one subprocess: the count is fixed when JAX starts) and over two processes of
one run (jax.distributed on localhost), and checkpoints written and restored on 4 devices and on
the two processes."""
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


def test_process_variables_are_checked(monkeypatch):
    for k in (DV.COORDINATOR_ENV, DV.PROCESSES_ENV, DV.PROCESS_ID_ENV):
        monkeypatch.delenv(k, raising=False)
    assert DV.processes_wanted() is None
    monkeypatch.setenv(DV.COORDINATOR_ENV, "localhost:1234")
    with pytest.raises(ValueError, match="missing: CEIL_JAX_NUM_PROCESSES, CEIL_JAX_PROCESS_ID"):
        DV.processes_wanted()
    monkeypatch.setenv(DV.PROCESSES_ENV, "2")
    monkeypatch.setenv(DV.PROCESS_ID_ENV, "1")
    assert DV.processes_wanted() == ("localhost:1234", 2, 1)
    for k, v, match in [(DV.PROCESS_ID_ENV, "2", r"CEIL_JAX_PROCESS_ID must be an integer in 0-1 \(CEIL_JAX_NUM_PROCESSES 2\)"),
                        (DV.PROCESS_ID_ENV, "-1", "CEIL_JAX_PROCESS_ID must be an integer in 0-1"),
                        (DV.PROCESSES_ENV, "0", "CEIL_JAX_NUM_PROCESSES must be a positive integer"),
                        (DV.COORDINATOR_ENV, "localhost", r"CEIL_JAX_COORDINATOR must be host:port \(port 1-65535\)"),
                        (DV.COORDINATOR_ENV, "localhost:70000", "must be host:port")]:
        with monkeypatch.context() as m:
            m.setenv(k, v)
            with pytest.raises(ValueError, match=match):
                DV.processes_wanted()
    monkeypatch.setenv(DV.PROCESSES_ENV, "1")
    monkeypatch.setenv(DV.PROCESS_ID_ENV, "0")
    assert DV.configure_processes() is None and jax.process_count() == 1  # one process starts nothing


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
    assert len(params) == 28  # 4 convolutions, 5 LayerNorms, 5 dense layers (J_com's head one): a kernel (scale) and a bias each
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
    layers).  (The same training over two processes of one run: the slow test below.)"""
    runs = device_runs(tmp_path, ["2x1", "2x4", "resume-2x4", "2x1-flax"])
    _same_training(runs["2x1"], runs["2x4"], "2 lanes on 4 devices")
    _same_training(runs["2x1-flax"], runs["2x1"], "kernels fast against flax", strict=False)
    for k, v in runs["2x4"].items():
        np.testing.assert_array_equal(runs["resume-2x4"][k], v, err_msg=f"resumed: {k}")


@pytest.mark.slow
def test_two_lanes_over_two_processes_train_as_on_one(tmp_path):
    """2 lanes over two processes of one run (tests/process_run.py), one lane each, checkpointed
    and restored there (orbax, each its own shards) one chunk before the end: as on one device.
    Slow (two more processes compiling the trainer, ~2 minutes of CPU); the default suite keeps the
    two-process mesh by hand (test_two_processes_lay_lanes_over_both_and_share_what_each_holds)."""
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(1) as pool:  # the two processes of one run, beside the 1-device baseline
        two = pool.submit(process_runs, tmp_path / "processes", "train")
        runs = device_runs(tmp_path, ["2x1"])
        processes, _ = two.result()
    _same_training(runs["2x1"], processes, "2 lanes on 2 processes")


@pytest.mark.slow
def test_lanes_and_batches_over_1_2_4_devices_train_the_same(tmp_path):
    """4 lanes over 1, 2, 4 devices (lane groups only); 1 lane over 1, 2, 4 (batch splits only)."""
    runs = device_runs(tmp_path, ["4x1", "4x2", "4x4", "1x1", "1x2", "1x4"])
    for lanes in (4, 1):
        for d in (2, 4):
            _same_training(runs[f"{lanes}x1"], runs[f"{lanes}x{d}"], f"{lanes} lanes on {d} devices")


def two_processes(argv_of, timeout=1200):
    """Start ``argv_of(process_id, port)`` as the two processes of one run (a free localhost port
    for the coordinator; the XLA flags less the fusion-emitter one, no forced host device count);
    returns [(exit code, output)] of each once both have ended."""
    import socket
    with socket.socket() as s:  # a free port for the coordinator
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                     if not f.startswith("--xla_cpu_use_fusion_emitters"))
    env = {k: v for k, v in os.environ.items() if k != DV.ENV} | {"XLA_FLAGS": flags}
    procs = [subprocess.Popen([sys.executable, *argv_of(i, port)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for i in range(2)]
    try:
        logs = [p.communicate(timeout=timeout)[0] for p in procs]
    finally:
        for p in procs:
            p.kill()
    return [(p.returncode, log) for p, log in zip(procs, logs)]


def _ok(ended):
    assert all(rc == 0 for rc, _ in ended), "\n".join(log[-3000:] for _, log in ended)
    return [log for _, log in ended]


def process_runs(tmp_path, mode):
    """tests/process_run.py MODE as two processes of one run (jax.distributed on localhost);
    returns (the arrays process 0 wrote, each process's output)."""
    tmp_path.mkdir(exist_ok=True)
    out, ckpt = tmp_path / "processes.npz", tmp_path / "ckpt"
    logs = _ok(two_processes(lambda i, port: [os.path.join(HERE, "process_run.py"), mode, str(out), str(ckpt), str(i),
                                              str(port)]))
    if not out.exists():
        return None, logs
    with np.load(out) as f:
        return dict(f), logs


def test_two_processes_lay_lanes_over_both_and_share_what_each_holds(tmp_path):
    """ceil_jax.devices across two processes of one run (jax.distributed, gloo): the mesh spans both
    processes' devices (lane 0 on process 0, lane 1 on 1; 1 lane splits its batch over both), a
    device count other than all of them and a layout that leaves a process idle are refused, a
    host tree placed on the mesh gives each process its own lane's row, ``host`` gathers it back,
    ``lane_local`` returns the lane a process holds (None for the other's), and ``share`` gives
    every process each row as its owner computed it (tests/process_run.py checks each by hand)."""
    _, logs = process_runs(tmp_path, "units")
    assert all("units ok" in log for log in logs), logs


def _same_run_folder(one, two, points):
    """Run folders ``one`` (one process) and ``two`` (two): the same metric rows (2 lanes x
    ``points`` evaluations; the loss terms to float32 rounding, since they come from other
    programs), the same snapshot index and snapshots (parameters to ATOL)."""
    import csv

    from ceil_jax.learner import DIAG_NAMES, LOSS_NAMES
    rows = {}
    for name in (one, two):
        with open(name / "metrics.csv") as f:
            rows[name] = list(csv.DictReader(f))
    assert len(rows[one]) == len(rows[two]) == 2 * points
    rounded = {f"loss_{n}" for n in LOSS_NAMES} | set(DIAG_NAMES)
    for a, b in zip(rows[one], rows[two]):
        for k in a:
            if k in rounded:
                np.testing.assert_allclose(float(b[k]), float(a[k]), rtol=1e-3, atol=1e-6, err_msg=k)
            elif k != "wall_s":
                assert a[k] == b[k], (k, a[k], b[k])
    snaps = [sorted(os.listdir(name / "checkpoints" / "evals")) for name in (one, two)]
    assert snaps[0] == snaps[1] and len(snaps[0]) == 2 * points + 1  # the snapshots and the index
    index = [open(name / "checkpoints" / "evals" / "index.jsonl").read() for name in (one, two)]
    assert index[0] == index[1] and index[0].count("\n") == 2 * points
    for f in snaps[0]:
        if f.endswith(".npz"):
            with np.load(one / "checkpoints" / "evals" / f) as x, np.load(two / "checkpoints" / "evals" / f) as y:
                assert set(x) == set(y)
                for k in x:
                    np.testing.assert_allclose(y[k], x[k], rtol=0, atol=ATOL, err_msg=f"{f} {k}")


@pytest.mark.slow
def test_two_processes_run_the_command_line_as_one_process(tmp_path):
    """``experiments/run.py --coordinator --num-processes 2 --process-id i`` (two processes, one
    lane each, checkpointing mid-run) writes the run folder that one process writes, process 0
    alone writing (``_same_run_folder``); so does the same run interrupted in both processes after
    its first checkpoint and continued with ``--resume``; and so does an adaptation (env_adapt)
    started with ``--init`` from that run folder's snapshot."""
    from ceil_jax import checkpoint as CK
    from cli_helpers import TINY, run_cli
    args = ["--algo", "ceil", "--seeds", "2", "--budget", "96", "--eval-every", "48", "--checkpoint-every", "48"]
    tiny = [a for a in TINY if a not in ("--seeds", "1")]
    run_py = os.path.join(os.path.dirname(HERE), "experiments", "run.py")

    def cli(argv, out):
        return lambda i, port: [run_py, *argv, *tiny, "--out", str(out), "--coordinator", f"localhost:{port}",
                                "--num-processes", "2", "--process-id", str(i)]

    one, two, part = tmp_path / "one", tmp_path / "two", tmp_path / "part"
    assert run_cli(*args, "--out", str(one)) == 0
    logs = _ok(two_processes(cli(args, two), timeout=1800))
    assert "done: final success" in logs[0] and "done" not in logs[1]  # process 0 speaks
    _same_run_folder(one, two, points=3)  # requests 0, 48, 96
    # interrupted in both processes at the first chunk after the checkpoint at 48 requests, resumed
    ended = two_processes(lambda i, port: [os.path.join(HERE, "process_run.py"), "interrupt", "48", "-", str(i),
                                           str(port), *args, *tiny, "--out", str(part)], timeout=1800)
    assert [rc for rc, _ in ended] == [3, 3], "\n".join(log[-3000:] for _, log in ended)
    assert not (part / "summary.json").exists() and CK.steps(str(part / "checkpoints" / "state"))
    logs = _ok(two_processes(cli([*args, "--resume"], part), timeout=1800))
    assert "resumed" in logs[0] and "resumed" not in logs[1]
    _same_run_folder(one, part, points=3)
    # an adaptation from the run folder's lane-0 snapshot closest to 0.5 (all are at 0: --init-unchecked)
    adapt = ["--algo", "ceil", "--seeds", "2", "--setting", "env_adapt", "--budget", "48", "--eval-every", "48",
             "--init", str(one), "--init-success", "0.5", "--init-lane", "0", "--init-unchecked"]
    assert run_cli(*adapt, "--out", str(tmp_path / "adapt_one")) == 0
    _ok(two_processes(cli(adapt, tmp_path / "adapt_two"), timeout=1800))
    _same_run_folder(tmp_path / "adapt_one", tmp_path / "adapt_two", points=2)
