"""Devices: the host device count on CPU and the mesh that lanes spread over.

On CPU, JAX starts with one device whatever the core count.  ``CEIL_JAX_HOST_DEVICES=N`` (set
before ``import ceil_jax``; ``experiments/run.py --host-devices N`` sets it) asks JAX for N CPU
devices before its backend starts, unless JAX had started already or the user set the count
(``jax_num_cpu_devices`` or XLA's ``--xla_force_host_platform_device_count``).  The default
stays JAX's one device: measured on the 2-core machine, XLA:CPU already keeps both cores busy
on one device (4 seeds: 0.419 s per update on 2 devices against 0.426 on 1; 1 seed: 0.122
against 0.110, its batch split in two; docs/performance.md).  On GPUs each GPU is one device.

A trainer of L lanes over D devices (``Config.devices``, default all local devices) lays them
on a (lane, batch) mesh: ``gcd(L, D)`` device groups each hold ``L / gcd`` lanes (unrolled
inside the device as on one device), and the ``D / gcd`` devices of a group split every
update's batch, their gradients summed; acting is repeated on each device of a group (it is a
few percent of the arithmetic), so that every lane computes the same thing whatever D is.

Several processes (several hosts, or several processes on one): ``CEIL_JAX_COORDINATOR=host:port``,
``CEIL_JAX_NUM_PROCESSES=N`` and ``CEIL_JAX_PROCESS_ID=i`` (``experiments/run.py --coordinator
--num-processes --process-id`` set them) start ``jax.distributed`` when ``ceil_jax`` is imported
(on CPU with gloo collectives).  The mesh is then built over every process's devices, in process
order, so each process holds the lane groups of its own devices and drives them: every process runs
the same driver loop on the same host-side counters (the small per-lane arrays the loop reads are
gathered, ``host``), each lane is evaluated by the process that holds it (``lane_local``) and the
results are shared (``share``); process 0 writes the outputs.
"""
from __future__ import annotations

import math
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

ENV = "CEIL_JAX_HOST_DEVICES"
COORDINATOR_ENV, PROCESSES_ENV, PROCESS_ID_ENV = "CEIL_JAX_COORDINATOR", "CEIL_JAX_NUM_PROCESSES", "CEIL_JAX_PROCESS_ID"
LANE, BATCH = "lane", "batch"


def host_devices_wanted() -> int | None:
    """The CPU device count asked for by ``CEIL_JAX_HOST_DEVICES`` (None: not set)."""
    text = os.environ.get(ENV, "").strip()
    if not text:
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n <= 0:
        raise ValueError(f"{ENV} must be a positive integer, got {text!r}")
    return n


def configure_host_devices() -> int | None:
    """Ask JAX for ``CEIL_JAX_HOST_DEVICES`` CPU devices if set, its backend has not started and
    the user has not chosen a count otherwise; returns the count set, or None."""
    wanted = host_devices_wanted()
    if wanted is None or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "") \
            or jax.config.jax_num_cpu_devices not in (-1, None):
        return None
    n = wanted
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started: keep what it has
        return None
    return n


def processes_wanted() -> tuple[str, int, int] | None:
    """(coordinator address, process count, this process's id) asked for by CEIL_JAX_COORDINATOR,
    CEIL_JAX_NUM_PROCESSES and CEIL_JAX_PROCESS_ID (None: none of them set); ValueError naming
    what is allowed when they are incomplete or out of range."""
    texts = [os.environ.get(k, "").strip() for k in (COORDINATOR_ENV, PROCESSES_ENV, PROCESS_ID_ENV)]
    if not any(texts):
        return None
    if not all(texts):
        missing = [k for k, t in zip((COORDINATOR_ENV, PROCESSES_ENV, PROCESS_ID_ENV), texts) if not t]
        raise ValueError(f"several processes need {COORDINATOR_ENV}, {PROCESSES_ENV} and {PROCESS_ID_ENV} "
                         f"together (--coordinator, --num-processes, --process-id); missing: {', '.join(missing)}")
    return check_processes(*texts, names=(COORDINATOR_ENV, PROCESSES_ENV, PROCESS_ID_ENV))


def check_processes(address: str, n, pid, names=("--coordinator", "--num-processes", "--process-id")):
    """(address, n, pid) checked: host:port with a port in 1-65535, n >= 1, 0 <= pid < n;
    ValueError naming what is allowed (``names``: what the user called them)."""
    host, _, port = str(address).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{names[0]} must be host:port (port 1-65535), got {address!r}")
    if not str(n).isdigit() or int(n) < 1:
        raise ValueError(f"{names[1]} must be a positive integer, got {n!r}")
    if not str(pid).isdigit() or int(pid) >= int(n):
        raise ValueError(f"{names[2]} must be an integer in 0-{int(n) - 1} ({names[1]} {n}), got {pid!r}")
    return str(address), int(n), int(pid)


def configure_processes() -> tuple[str, int, int] | None:
    """Start ``jax.distributed`` as CEIL_JAX_COORDINATOR / _NUM_PROCESSES / _PROCESS_ID ask
    (gloo collectives on CPU), before JAX's backend starts; returns what was asked, or None.  A
    count of 1 starts nothing."""
    wanted = processes_wanted()
    if wanted is None or wanted[1] == 1:
        return None
    address, n, pid = wanted
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(address, num_processes=n, process_id=pid)
    return wanted


def processes() -> int:
    return jax.process_count()


def host(x) -> np.ndarray:
    """``x`` as a numpy array on this host, gathered from every process when it is spread over
    several (a collective: every process must call it)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def share(rows: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """Row i of ``rows`` [n, k] as the process ``owner[i]`` computed it, on every process (each
    process fills the rows it owns; a collective when there are several processes)."""
    if jax.process_count() == 1:
        return rows
    from jax.experimental import multihost_utils
    bits = np.ascontiguousarray(rows, np.float64).view(np.uint32)  # float64 as bits: JAX would round it to float32
    every = np.asarray(multihost_utils.process_allgather(bits)).view(np.float64)  # [P, n, k]
    return every[np.asarray(owner, int), np.arange(len(owner))]


def writes() -> bool:
    """Whether this process writes a run's outputs (process 0 of several; the only one otherwise)."""
    return jax.process_index() == 0


def barrier(name: str):
    """Wait until every process reaches the barrier ``name`` (nothing with one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


def split(lanes: int, batch: int, devices: int) -> tuple[int, int]:
    """(lane groups, batch splits) of ``lanes`` lanes over ``devices`` devices: gcd(lanes,
    devices) groups, and each group's remaining devices split the batch as far as a divisor of
    both allows (so ``groups * splits <= devices``; devices beyond it stay idle)."""
    groups = math.gcd(lanes, devices)
    rest = devices // groups
    return groups, max(d for d in range(1, rest + 1) if rest % d == 0 and batch % d == 0)


class Layout:
    """Where a trainer's lanes live: ``mesh`` of shape (lane groups, batch splits)."""

    def __init__(self, lanes: int, batch: int, devices: int | None = None):
        self.processes = jax.process_count()
        if self.processes > 1:
            self._init_processes(lanes, batch, devices)
            return
        local = jax.local_devices()
        want = len(local) if devices is None else devices
        if want > len(local):
            raise ValueError(
                f"devices={want} but this process has {len(local)} local device(s) ({local[0].platform}); "
                f"allowed: 1-{len(local)} or None (all). On CPU start with {ENV}={want} "
                f"(experiments/run.py --host-devices {want}) before JAX starts")
        if want < 1:
            raise ValueError(f"devices must be a positive integer or None (all), got {want!r}")
        self.lane_groups, self.batch_splits = split(lanes, batch, want)
        self.devices = self.lane_groups * self.batch_splits
        self.lanes, self.batch = lanes, batch
        self.mesh = Mesh(np.array(local[:self.devices]).reshape(self.lane_groups, self.batch_splits), (LANE, BATCH))
        self.lane_sharding = NamedSharding(self.mesh, PartitionSpec(LANE))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())

    def _init_processes(self, lanes, batch, devices):
        """The mesh over the devices of every process, in process order."""
        pool = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
        if devices not in (None, len(pool)):
            raise ValueError(f"devices={devices}: with {self.processes} processes the lanes spread over all "
                             f"{len(pool)} devices of the processes; allowed: None (all) or {len(pool)}")
        self.lane_groups, self.batch_splits = split(lanes, batch, len(pool))
        self.devices = self.lane_groups * self.batch_splits
        if self.devices < len(pool):
            raise ValueError(f"{lanes} lane(s) with batch {batch} use {self.devices} of the {len(pool)} devices of "
                             f"{self.processes} processes (gcd(lanes, devices) lane groups, the batch split by a "
                             "divisor of both), leaving some process idle; choose seeds x values that divide the "
                             "device count, or a batch size it divides")
        self.lanes, self.batch = lanes, batch
        self.mesh = Mesh(np.array(pool).reshape(self.lane_groups, self.batch_splits), (LANE, BATCH))
        self.lane_sharding = NamedSharding(self.mesh, PartitionSpec(LANE))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())

    def lane_process(self, lane: int) -> int:
        """The process that holds (and evaluates) ``lane``."""
        return self.lane_device(lane).process_index

    def lane_local(self, tree, lane: int):
        """``lane``'s slice of ``tree`` (leading lane axis) on one device of this process, or None
        where another process holds it.  With one process: on the mesh's first device."""
        if self.processes == 1:
            return jax.device_put(jax.tree.map(lambda x: x[lane], tree), self.mesh.devices.flat[0])
        if self.lane_process(lane) != jax.process_index():
            return None

        def pick(x):
            if not isinstance(x, jax.Array) or x.is_fully_addressable:
                return jax.device_put(np.asarray(x)[lane], self.lane_device(lane))
            for s in x.addressable_shards:
                rows = s.index[0]
                if (rows.start or 0) <= lane < (x.shape[0] if rows.stop is None else rows.stop):
                    return s.data[lane - (rows.start or 0)]
            raise AssertionError(f"lane {lane} is not in this process's shards")
        return jax.tree.map(pick, tree)

    def host_args(self, args):
        """Arguments of a program over the mesh as host values (numpy) where there are several
        processes (each process passes the same values; arrays committed to one local device
        cannot enter a program over other processes' devices); unchanged with one process."""
        return jax.device_get(args) if self.processes > 1 else args

    @property
    def lanes_per_group(self) -> int:
        return self.lanes // self.lane_groups

    def lane_device(self, lane: int):
        """The first device of the group that holds ``lane``."""
        return self.mesh.devices[lane // self.lanes_per_group, 0]

    def place(self, tree):
        """``tree`` (leading lane axis on every leaf) laid out over the mesh's lane groups (on one
        device: on that device).  On one device the arrays come back *committed* to it while the
        plain programs' outputs are not, so the first chunk after a restore or an adaptation's
        start traces act and update once more (measured: one extra compile of each per resume;
        the values are the same either way)."""
        if self.devices == 1:
            return jax.device_put(tree, self.mesh.devices.flat[0])
        if self.processes > 1:
            return jax.tree.map(self._global, tree)
        return jax.device_put(tree, self.lane_sharding)

    def _global(self, x):
        """One leaf as an array over every process's devices: kept if it already is one, else
        built from its host value (the same on every process)."""
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return x if x.sharding.is_equivalent_to(self.lane_sharding, x.ndim) else jax.device_put(x, self.lane_sharding)
        value = np.asarray(x)
        return jax.make_array_from_callback(value.shape, self.lane_sharding, lambda index: value[index])

    def __repr__(self):
        where = f" of {self.processes} processes" if self.processes > 1 else ""
        return (f"Layout({self.lanes} lanes over {self.devices} device(s){where}: {self.lane_groups} lane group(s) x "
                f"{self.batch_splits} batch split(s))")
