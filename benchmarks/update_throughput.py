"""The trainer's update step alone, for lanes x devices x kernels x batch (issue 21): wall and
CPU seconds per call, gradient samples/s and the model's GFLOP/s, beside a float32 matmul timed
in the same process.  One JSON line per configuration, each measured in a fresh subprocess
(the CPU device count is fixed when JAX starts).

Each configuration: the default preset of ``--algo`` with the CLI's 32 worlds, its replay
filled by two acting chunks, one update call to compile, then the best of three windows of
``--calls`` calls.  ``--configs`` lists LANES:DEVICES:KERNELS[:BATCH] entries.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def one(spec: str, algo: str, calls: int) -> dict:
    import jax
    import jax.numpy as jnp

    from ceil_jax import Config
    from ceil_jax import driver as DR
    from learning_throughput import matmul_gflops, model_flops_per_sample

    parts = spec.split(":")
    lanes, devices, kernels = int(parts[0]), int(parts[1]), parts[2]
    kw = {"batch_size": int(parts[3])} if len(parts) > 3 else {}
    cfg = Config(algo=algo, seeds=lanes, devices=devices, kernels=kernels, n_worlds=32, replay_capacity=100_000,
                 budget=10 ** 9, **kw)
    run = DR.Run(cfg, jax.random.PRNGKey(0))
    tr = run.trainer
    for _ in range(2):
        run._act()
    active = jnp.ones(lanes, bool)
    t0 = time.perf_counter()
    run.learner, _ = tr.update(run.learner, run.values, active)
    jax.block_until_ready(run.learner.params)
    compile_s = time.perf_counter() - t0
    best, best_cpu = float("inf"), float("inf")
    for _ in range(3):
        t0, c0 = time.perf_counter(), os.times()
        for _ in range(calls):
            run.learner, _ = tr.update(run.learner, run.values, active)
        jax.block_until_ready(run.learner.params)
        c1 = os.times()
        best = min(best, (time.perf_counter() - t0) / calls)
        best_cpu = min(best_cpu, (c1.user - c0.user + c1.system - c0.system) / calls)
    model = model_flops_per_sample(cfg) * (4 if tr.terms.td else 3) * cfg.batch_size * lanes
    peak = matmul_gflops()
    return {"benchmark": "update_throughput", "algo": algo, "lanes": lanes, "devices": tr.layout.devices,
            "lane_groups": tr.layout.lane_groups, "batch_splits": tr.layout.batch_splits, "kernels": kernels,
            "batch": cfg.batch_size, "compile_s": compile_s, "s_per_update": best, "cpu_s_per_update": best_cpu,
            "gradient_samples_per_s": lanes * cfg.batch_size / best, "model_gflops": model / best / 1e9,
            "matmul_gflops": peak, "share_of_matmul_peak": model / best / 1e9 / peak, "jax": jax.__version__,
            "cpus": os.cpu_count()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default="4:1:flax,4:1:fast,4:2:fast,1:1:flax,1:1:fast,1:2:fast")
    ap.add_argument("--algo", default="ceil")
    ap.add_argument("--calls", type=int, default=5)
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        sys.path.insert(0, HERE)
        print(json.dumps(one(args.one, args.algo, args.calls)), flush=True)
        return
    for spec in args.configs.split(","):
        devices = spec.split(":")[1]
        env = dict(os.environ, CEIL_JAX_HOST_DEVICES=devices)
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--one", spec, "--algo", args.algo,
                              "--calls", str(args.calls)], env=env, capture_output=True, text=True)
        lines = [x for x in out.stdout.splitlines() if x.startswith("{")]
        if out.returncode or not lines:
            raise SystemExit(f"{spec} failed: {out.stderr[-2000:]}")
        print(lines[-1], flush=True)


if __name__ == "__main__":
    main()
