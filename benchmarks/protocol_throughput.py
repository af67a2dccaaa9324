"""Protocol throughput (issue: interaction protocol).

Prints one JSON line: micro-steps/s of the batched protocol driven by the scripted oracle talker
and by the uniformly random legal policy, for 64 and 1024 conversations, and feedback requests/s.
The policy's own work (for the talker: one more valid-chain query per world) is included.  Bank
regeneration between chunks is timed in.  Compile time is reported apart from run time.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time

import jax

from ceil_jax import Config
from ceil_jax import scripted as Pol
from ceil_jax import protocol as P


def measure(policy_name, n_worlds, chunk, repeats):
    policy = {"oracle_talker": Pol.oracle_talker(), "random": Pol.random_policy()}[policy_name]
    proto = P.make(Config(algo="ceil", teacher="top_down", n_worlds=n_worlds))
    values = Config(preset="paper").values()
    roll = jax.jit(functools.partial(P.rollout, proto, policy, None), static_argnums=(3,))
    refresh = jax.jit(proto.refresh_bank)
    t0 = time.perf_counter()
    s = proto.init(jax.random.PRNGKey(0))
    s, em = roll(s, jax.random.PRNGKey(1), values, chunk)
    s = refresh(s, jax.random.PRNGKey(2))
    jax.block_until_ready(s)
    compile_s = time.perf_counter() - t0
    r0 = int(s.requests)
    t0 = time.perf_counter()
    for i in range(repeats):
        s, em = roll(s, jax.random.PRNGKey(10 + i), values, chunk)
        s = refresh(s, jax.random.PRNGKey(100 + i))
    jax.block_until_ready(s)
    dt = time.perf_counter() - t0
    return {"policy": policy_name, "worlds": n_worlds, "micro_steps_per_s": n_worlds * chunk * repeats / dt,
            "requests_per_s": (int(s.requests) - r0) / dt, "compile_s": compile_s, "run_s": dt}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--chunk", type=int, default=64, help="micro-steps per jitted chunk")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rows = []
    for policy in ("oracle_talker", "random"):
        for n in (64, 1024):
            reps = 2 if args.quick else (30 if n == 64 else 6)
            rows.append(measure(policy, n, args.chunk, reps))
    print(json.dumps({"benchmark": "protocol_throughput", "jax": jax.__version__, "machine": platform.machine(),
                      "cpus": os.cpu_count(), "chunk": args.chunk, "results": rows}))


if __name__ == "__main__":
    main()
