"""Can JAX's CPU backend run one program over two local processes (issue 21's multi-host path)?

    python research/probes/multiprocess_gloo.py          # starts processes 0 and 1 and prints theirs

Each process: gloo collectives, ``jax.distributed.initialize`` on localhost, a ('lane',) mesh
over the global device list (one CPU device per process), a lane-sharded array made from each
process's own row, a jitted program whose output stays lane-sharded, a cross-process sum, and
``multihost_utils.process_allgather``.  Session 15, JAX 0.10.2: both processes printed 2
processes, their own shard ([[2, 2, 2]] and [[4, 4, 4]]), the sum 9.0 and the gathered
[[2, 2, 2], [4, 4, 4]].
"""
import argparse
import os
import subprocess
import sys


def worker(pid: int, port: int):
    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.config.update("jax_num_cpu_devices", 1)
    jax.distributed.initialize(f"localhost:{port}", num_processes=2, process_id=pid)
    import numpy as np
    from jax.experimental import multihost_utils as mu
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(jax.devices()), ("lane",))
    lanes = NamedSharding(mesh, PartitionSpec("lane"))
    x = jax.make_array_from_process_local_data(lanes, np.full((1, 3), float(pid + 1), np.float32), (2, 3))
    y = jax.jit(lambda a: a * 2, out_shardings=lanes)(x)
    total = jax.jit(lambda a: a.sum())(x)
    print(f"process {pid}: {jax.process_count()} processes, {len(jax.devices())} devices, own shard "
          f"{[np.asarray(s.data).tolist() for s in y.addressable_shards]}, sum {float(total)}, gathered "
          f"{mu.process_allgather(y, tiled=True).tolist()}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--port", type=int, default=12355, help="the coordinator's port on localhost (default 12355)")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)  # the process id of a started process
    args = ap.parse_args(argv)
    if args.worker is not None:
        worker(args.worker, args.port)
        return 0
    procs = [subprocess.Popen([sys.executable, __file__, "--worker", str(i), "--port", str(args.port)]) for i in range(2)]
    return max(p.wait(timeout=300) for p in procs)


if __name__ == "__main__":
    sys.exit(main())
