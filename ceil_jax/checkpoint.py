"""Orbax checkpoints of a training ``Run`` that resume exactly.

A checkpoint step (named by the total requests of all lanes) holds two items:
  state  the Learner pytree: parameters, optimizer, target network, replay and outcome ring,
         protocol state (worlds, stacks, pending records, layout bank), teacher rho, known set,
         counters and PRNG keys of every lane;
  meta   JSON: the driver's counters (chunks, updates, evaluation schedule, accumulators), the
         metric rows so far and the configuration they belong to.

Two checks guard a resume (orbax keeps no checksum of its own):
  - ``<step>/files.sha256.json``, written after the step is saved: the sha256 of every file of the
    state item. ``restore`` compares it before orbax reads anything, so a truncated or edited file
    is refused before orbax starts reading (orbax's reads of a damaged file fail part-way and
    leave its pending reads behind). A step without it (older checkpoints) skips this check;
  - the meta item's ``digest``: the sha256 of every restored array and of the meta item itself.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import jax
import numpy as np
import orbax.checkpoint as ocp

from . import devices as DV
from .config import Config
from .network import PAPER_ENCODER


def _manager(directory: str, max_to_keep: int | None = 2, read_only: bool = False) -> ocp.CheckpointManager:
    """An orbax manager of ``directory``; ``read_only``: one that only lists and restores (it
    creates nothing and keeps every step).  Not orbax's own ``read_only`` option: with it orbax logs
    a WARNING for the directory and for each option it changes, lines that tell a user nothing."""
    opts = ocp.CheckpointManagerOptions(max_to_keep=None if read_only else max_to_keep, create=not read_only,
                                        enable_async_checkpointing=False)
    return ocp.CheckpointManager(os.path.abspath(directory), options=opts, item_names=("state", "meta"))


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return {"__ndarray__": x.tolist(), "dtype": str(x.dtype)}
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _unjson(x):
    if isinstance(x, dict) and "__ndarray__" in x:
        return np.asarray(x["__ndarray__"], dtype=x["dtype"])
    if isinstance(x, dict):
        return {k: _unjson(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_unjson(v) for v in x]
    return x


def _digest(state, meta: dict) -> str:
    """sha256 of every array of ``state`` and of ``meta`` (without its own digest)."""
    h = hashlib.sha256(json.dumps({k: v for k, v in meta.items() if k != "digest"}, sort_keys=True).encode())
    for leaf in jax.tree.leaves(state):
        a = DV.host(leaf)  # (several processes: gathered, so that every process writes the same digest)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


FILE_DIGESTS = "files.sha256.json"


def _file_digests(step_dir: str) -> dict:
    """{path relative to ``step_dir``: sha256} of every file of the step's state item."""
    out = {}
    for root, _, files in os.walk(os.path.join(step_dir, "state")):
        for f in files:
            path = os.path.join(root, f)
            h = hashlib.sha256()
            with open(path, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            out[os.path.relpath(path, step_dir)] = h.hexdigest()
    return dict(sorted(out.items()))


def config_dict(config: Config) -> dict:
    """Every flat field of ``config`` (the form of a run's config.json and a checkpoint's meta)."""
    return config.as_dict()


# Config fields added after runs were written, with the value that reproduces what those runs
# did: a saved configuration without the field ran with that value.
# (kernels: runs before issue 21's fast kernels computed the network with flax's layers.)
# (encoder, jcom: the paper's network; SPEC 7c's fields: a ceil run before them took [do] by the
# gate and its classifier learnt from the outcomes of [do] alone.)
ADDED_FIELDS = {"rho_rule": "pops", "level_rule": "depth", "kernels": "flax", "exec_noops": "imitate",
                "encoder": list(PAPER_ENCODER), "jcom": "shared", "jcom_bound": "none", "jcom_target": "td", "activation": "relu", "do_explore": "take", "hindsight_judge": "teacher",
                "margin_push": "both", "own_episodes": 0.0, "own_mode": "talk", "redo_every": 0, "redo_threshold": 0.1,
                "idle_lanes": "compute"}


def added_fields(saved: dict) -> dict:
    """ADDED_FIELDS, with the fields whose value before them depended on the algorithm."""
    executes = saved.get("algo") in ("ceil", "ahil")
    return ADDED_FIELDS | {"do_rule": "gate" if executes else "none",
                           "success_labels": "outcomes" if executes else "hindsight"}


# Fields a --resume or --extend may change: they decide what is computed for a lane with nothing
# due, never a lane's values (bitwise equal at XLA's default flags, tests/test_idle_lanes.py), so a
# run written before them, or under the other value, continues under the one given.
RESUME_FREE = ("idle_lanes",)


def config_differences(saved: dict, config: Config, ignore: tuple[str, ...] = ()) -> dict:
    """{field: (saved value, given value)} where a saved configuration (a run's config.json or a
    checkpoint's meta) and ``config`` differ, but for the fields in ``ignore``; fields the saved
    one predates take ``added_fields``."""
    given = json.loads(json.dumps(config_dict(config)))
    saved = added_fields(saved) | saved
    return {k: (saved.get(k), given.get(k)) for k in sorted(set(saved) | set(given))
            if saved.get(k) != given.get(k) and k not in ignore}


def save(directory: str, run, max_to_keep: int | None = 2) -> int:
    """Save ``run`` as a step named by its total requests; returns the step."""
    step = int(DV.host(run.learner.proto.requests).sum())
    meta = {"counters": _jsonable(run.counters), "rows": _jsonable(run.rows), "config": config_dict(run.config),
            "values": {f.name: np.asarray(getattr(run.values, f.name)).tolist()
                       for f in dataclasses.fields(run.values)}}
    meta = json.loads(json.dumps(meta))  # as it will be read back
    meta["digest"] = _digest(run.learner, meta)
    with _manager(directory, max_to_keep) as mngr:
        mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(run.learner),
                                                meta=ocp.args.JsonSave(meta)), force=True)
        mngr.wait_until_finished()
    step_dir = os.path.join(os.path.abspath(directory), str(step))
    if DV.writes():  # (several processes: orbax has written every process's shards by now)
        with open(os.path.join(step_dir, FILE_DIGESTS), "w") as fh:
            json.dump(_file_digests(step_dir), fh, indent=0)
    DV.barrier(f"ceil_jax checkpoint {step}")
    return step


def steps(directory: str) -> list[int]:
    if not os.path.isdir(directory):
        return []
    with _manager(directory, read_only=True) as mngr:
        return sorted(mngr.all_steps())


def read_meta(directory: str, step: int | None = None) -> dict:
    with _manager(directory, read_only=True) as mngr:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {directory}")
        return json.loads(json.dumps(mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]))


def restore(directory: str, run, step: int | None = None, other_budget: bool = False):
    """Load a checkpoint into ``run`` (built with the same config and lanes; ``other_budget``: the
    same but for ``budget``, to extend a finished run); returns ``run``.

    Raises FileNotFoundError when there is none and ValueError when it does not fit the run."""
    with _manager(directory, read_only=True) as mngr:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {directory}")
        step_dir = os.path.join(os.path.abspath(directory), str(step))
        if os.path.exists(os.path.join(step_dir, FILE_DIGESTS)):
            try:
                with open(os.path.join(step_dir, FILE_DIGESTS)) as fh:
                    saved = json.load(fh)
            except (OSError, ValueError):
                saved = None
            if saved != _file_digests(step_dir):
                raise ValueError(f"checkpoint {step} in {directory} does not match the file digests saved with it "
                                 f"({FILE_DIGESTS}: truncated, edited or missing files)")
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), run.learner)
        try:
            out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                                             meta=ocp.args.JsonRestore()))
        except Exception as e:  # orbax raises several types for unreadable or mismatched data
            detail = (str(e).strip().splitlines() or [""])[0][:200]
            raise ValueError(f"checkpoint {step} in {directory} cannot be restored into this run (truncated or "
                             f"corrupt files, or written by a version of ceil_jax whose learner state had other "
                             f"fields: resume with the version that wrote it, versions.ceil_jax_commit in config.json): "
                             f"{type(e).__name__}: {detail}") from e
    meta = out["meta"]
    if "digest" in meta and meta["digest"] != _digest(out["state"], meta):
        raise ValueError(f"checkpoint {step} in {directory} does not match the digest saved with it "
                         "(edited or corrupt files)")
    differ = config_differences(meta["config"], run.config, ignore=RESUME_FREE)
    if other_budget:
        differ.pop("budget", None)
    if differ:
        raise ValueError(f"checkpoint {step} in {directory} was written by another configuration")
    run.learner = run.trainer.place(out["state"])
    run.counters = run.counters | _unjson(meta["counters"])  # counters added since keep their fresh start
    run.rows = _unjson(meta["rows"])
    return run
