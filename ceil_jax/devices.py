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
"""
from __future__ import annotations

import math
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

ENV = "CEIL_JAX_HOST_DEVICES"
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
        return jax.device_put(tree, self.lane_sharding)

    def __repr__(self):
        return (f"Layout({self.lanes} lanes over {self.devices} device(s): {self.lane_groups} lane group(s) x "
                f"{self.batch_splits} batch split(s))")
