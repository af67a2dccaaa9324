"""Can JAX's CPU backend run one program over two local processes (issue 21's multi-host path)?

    python research/probes/multiprocess_gloo.py          # starts processes 0 and 1 and prints theirs

Each process: gloo collectives, ``jax.distributed.initialize`` on localhost, a ('lane',) mesh
over the global device list (one CPU device per process), a lane-sharded array made from each
process's own row, a jitted program whose output stays lane-sharded, a cross-process sum, and
``multihost_utils.process_allgather``.  Session 15, JAX 0.10.2: both processes printed 2
processes, their own shard ([[2, 2, 2]] and [[4, 4, 4]]), the sum 9.0 and the gathered
[[2, 2, 2], [4, 4, 4]].
"""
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


if __name__ == "__main__":
    if len(sys.argv) == 3:
        worker(int(sys.argv[1]), int(sys.argv[2]))
    else:
        port = 12355
        procs = [subprocess.Popen([sys.executable, __file__, str(i), str(port)]) for i in range(2)]
        sys.exit(max(p.wait(timeout=300) for p in procs))
