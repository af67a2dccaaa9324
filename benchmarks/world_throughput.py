"""World and oracle throughput on this machine (issue: foundation).

Prints one JSON line: world steps/s with uniformly random primitive actions and auto-reset of
finished episodes (success or the episode cap), for 1, 64 and 1024 worlds; and valid_chain +
expert-action queries/s at 1024 worlds.  Auto-reset draws from a layout bank that is regenerated
(a full procedural reset of ``bank`` layouts) once per chunk, and that regeneration is timed in.
Compile time is reported apart from run time.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp

from ceil_jax import oracle as O
from ceil_jax import tasks as T
from ceil_jax import world as W


def world_rollout(n_worlds: int, chunk: int, cap: int):
    params = W.LayoutParams.train()
    task = T.index("bake_pork")

    @jax.jit
    def new_bank(key):
        return W.make_bank(key, task, params, max(n_worlds, 64))

    @jax.jit
    def run_chunk(states, bank, key):
        def body(carry, k):
            s, cursor = carry
            a = jax.random.randint(k, (n_worlds,), 0, 9)
            s = jax.vmap(W.step)(s, a)
            done = jax.vmap(W.success)(s) | (s.steps >= cap)
            s, cursor = W.reset_done(s, done, bank, cursor)
            return (s, cursor), jnp.sum(done)

        (states, _), dones = jax.lax.scan(body, (states, jnp.int32(0)), jax.random.split(key, chunk))
        return states, dones.sum()

    return new_bank, run_chunk


def time_world(n_worlds, chunk, repeats, cap=280):
    new_bank, run_chunk = world_rollout(n_worlds, chunk, cap)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    bank = new_bank(key)
    states = W.take(bank, jnp.arange(n_worlds) % bank.steps.shape[0])
    states, _ = run_chunk(states, bank, key)
    jax.block_until_ready(states)
    compile_s = time.perf_counter() - t0
    episodes = 0
    t0 = time.perf_counter()
    for i in range(repeats):
        k = jax.random.PRNGKey(i + 1)
        bank = new_bank(k)
        states, d = run_chunk(states, bank, k)
        episodes += int(d)
    jax.block_until_ready(states)
    dt = time.perf_counter() - t0
    return {"worlds": n_worlds, "steps_per_s": n_worlds * chunk * repeats / dt,
            "episodes_reset": episodes, "compile_s": compile_s, "run_s": dt}


def time_oracle(n_worlds, repeats):
    keys = jax.random.split(jax.random.PRNGKey(5), n_worlds)
    tasks = jnp.asarray([9, 11, 16] * (n_worlds // 3 + 1))[:n_worlds]
    states = jax.jit(jax.vmap(W.reset, in_axes=(0, 0, None)))(keys, tasks, W.LayoutParams.train())
    # vary the instance: random inventories so chains of every depth are exercised
    inv = jax.random.randint(jax.random.PRNGKey(6), (n_worlds, 19), 0, 2).astype(jnp.uint8)
    states = states.replace(inventory=inv)
    query = jax.jit(jax.vmap(lambda s, t: O.valid_chain(s, t, 0)))
    t0 = time.perf_counter()
    jax.block_until_ready(query(states, tasks))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = query(states, tasks)
    jax.block_until_ready(out)
    dt = time.perf_counter() - t0
    return {"worlds": n_worlds, "queries_per_s": n_worlds * repeats / dt, "compile_s": compile_s}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--chunk", type=int, default=256, help="steps per jitted chunk")
    ap.add_argument("--quick", action="store_true", help="fewer repeats (for smoke tests)")
    args = ap.parse_args()
    reps = {1: 20, 64: 20, 1024: 8} if not args.quick else {1: 2, 64: 2, 1024: 1}
    world = [time_world(n, args.chunk, reps[n]) for n in (1, 64, 1024)]
    oracle = time_oracle(1024, 50 if not args.quick else 3)
    print(json.dumps({
        "benchmark": "world_throughput", "jax": jax.__version__, "machine": platform.machine(),
        "cpus": os.cpu_count(), "chunk": args.chunk,
        "world": world, "oracle": oracle,
        "world_steps_per_s_1024": world[-1]["steps_per_s"],
        "oracle_queries_per_s_1024": oracle["queries_per_s"],
    }))


if __name__ == "__main__":
    main()
