"""Policy snapshots and policy files: what an adaptation run starts from (SPEC 7, 7b).

A run folder keeps a light snapshot of every lane at every evaluation point in
``checkpoints/evals/`` (``r<requests>_lane<lane>.npz``: the lane's parameters, known set and the
performance teacher's rho; ``index.jsonl``: one line per snapshot with its unseen success).

A **policy file** is one snapshot made portable: the same arrays plus ``meta`` (a JSON string:
the algorithm, teacher, preset and network fields it was trained with, where it came from, its
unseen success and requests) and ``sha256`` (of the arrays and meta), checked when it is read.

SPEC 7b's rules for the start of an adaptation, applied by ``choose``:
  * from a run folder, the snapshot of a named lane whose unseen success is closest to a stated
    target (ties: the earlier one), never the first one above a threshold;
  * a start whose success is 0 is refused (an untrained policy is no pre-training);
  * its algorithm and teacher must be the adapting run's, and its network the adapting run's.
``unchecked=True`` (``--init-unchecked``) waives the first two checks, in so many words.
"""
from __future__ import annotations

import hashlib
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from . import devices as DV
from .config import Config, Values
from .network import PAPER_ENCODER

FOLDER = os.path.join("checkpoints", "evals")
INDEX = "index.jsonl"
# the Config fields a policy's parameters depend on (they must match to load them)
NETWORK_FIELDS = ("intention_input", "norm", "encoder", "jcom", "activation")
# what a run folder or policy file from before a network field existed was trained with
_BEFORE = {"encoder": PAPER_ENCODER, "jcom": "shared", "activation": "relu"}


def _network_field(cfg: dict, name: str):
    """A network field of a config.json or policy meta, as the Config holds it (tuples)."""
    v = cfg.get(name, _BEFORE.get(name))
    return tuple(v) if isinstance(v, list) else v
MATCHED_FIELDS = ("algo", "teacher")


class SnapshotError(ValueError):
    """A snapshot or policy file that cannot be used as asked; the message is one line."""


def save(out: str, learner, lane: int, requests: int, success: float):
    """Append lane ``lane`` of ``learner`` (params, known set, rho) to the snapshots of run folder
    ``out``, with its unseen success (several processes: every one calls it, process 0 writes)."""
    arrays = arrays_of(learner, lane)
    if not DV.writes():
        return
    folder = os.path.join(out, FOLDER)
    os.makedirs(folder, exist_ok=True)
    name = f"r{requests:012d}_lane{lane}.npz"
    np.savez(os.path.join(folder, name), **arrays)
    with open(os.path.join(folder, INDEX), "a") as f:
        f.write(json.dumps({"file": name, "lane": lane, "requests": requests, "eval_success": success}) + "\n")


def arrays_of(learner, lane: int) -> dict:
    """{'known', 'rho', 'params/<path>'...} of one lane, as numpy arrays (several processes: a
    collective, the lane gathered to every process)."""
    pick = lambda x: np.asarray(x[lane]) if DV.processes() == 1 else DV.host(x)[lane]  # noqa: E731
    arrays = {"known": pick(learner.proto.known), "rho": pick(learner.proto.rho)}
    for path, leaf in jax.tree_util.tree_flatten_with_path(learner.params)[0]:
        arrays["params/" + jax.tree_util.keystr(path)] = pick(leaf)
    return arrays


def entries(run_folder: str) -> list[dict]:
    """The snapshot index of a run folder; SnapshotError if it has none or it is unreadable."""
    index = os.path.join(run_folder, FOLDER, INDEX)
    if not os.path.exists(index):
        raise SnapshotError(f"--init {run_folder!r} has no evaluated policies (expected {index})")
    try:
        with open(index) as f:
            out = [json.loads(line) for line in f if line.strip()]
        for e in out:
            e["file"], e["lane"], e["requests"], e["eval_success"] = (str(e["file"]), int(e["lane"]),
                                                                     int(e["requests"]), float(e["eval_success"]))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SnapshotError(f"--init {run_folder!r}: unreadable {index} ({type(e).__name__}: {e})") from None
    if not out:
        raise SnapshotError(f"--init {run_folder!r} has no evaluated policies ({index} is empty)")
    return out


def closest(run_folder: str, target: float, lane: int | None = None) -> dict:
    """The snapshot entry of ``lane`` (required when the run has several) whose unseen success is
    closest to ``target`` (ties: fewest requests)."""
    es = entries(run_folder)
    lanes = sorted({e["lane"] for e in es})
    if lane is None:
        if len(lanes) > 1:
            raise SnapshotError(f"--init {run_folder!r} has lanes {lanes}: name one with --init-lane")
        lane = lanes[0]
    if lane not in lanes:
        raise SnapshotError(f"--init-lane {lane}: {run_folder!r} has lanes {lanes}")
    mine = [e for e in es if e["lane"] == lane]
    return min(mine, key=lambda e: (abs(e["eval_success"] - target), e["requests"]))


def _digest(arrays: dict, meta: str) -> str:
    h = hashlib.sha256(meta.encode())
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def export(run_folder: str, entry: dict, dest: str) -> dict:
    """Write the snapshot ``entry`` of ``run_folder`` as a policy file at ``dest``; returns its meta."""
    cfg = json.load(open(os.path.join(run_folder, "config.json")))["config"]
    with np.load(os.path.join(run_folder, FOLDER, entry["file"])) as f:
        arrays = dict(f)
    meta = {f: cfg[f] for f in MATCHED_FIELDS + ("preset", "task", "success_head", "kernel_init")} | {
        f: _network_field(cfg, f) for f in NETWORK_FIELDS} | {
        "source": os.path.basename(os.path.normpath(run_folder)), "lane": entry["lane"],
        "requests": entry["requests"], "eval_success": entry["eval_success"]}
    text = json.dumps(meta, sort_keys=True)
    os.makedirs(os.path.dirname(os.path.abspath(dest)), exist_ok=True)
    np.savez_compressed(dest, **arrays, meta=np.array(text), sha256=np.array(_digest(arrays, text)))
    return meta


def read(path: str) -> tuple[dict, dict | None]:
    """(arrays, meta) of a policy file (meta checked against its sha256) or of a run folder's
    snapshot file (meta None)."""
    try:
        with np.load(path) as f:
            data = dict(f)
    except (OSError, ValueError) as e:
        raise SnapshotError(f"cannot read the policy {path!r}: {e}") from None
    if "meta" not in data:
        return data, None
    text, digest = str(data.pop("meta")), str(data.pop("sha256", ""))
    if _digest(data, text) != digest:
        raise SnapshotError(f"the policy file {path!r} does not match its sha256 (damaged or edited)")
    return data, json.loads(text)


def policy_config(meta: dict) -> Config:
    """The configuration a policy file's ``meta`` records (algorithm, teacher, preset, task, heads,
    network fields: what its evaluation depends on); other fields take Config's defaults."""
    fields = {k: meta[k] for k in MATCHED_FIELDS + ("preset", "task", "success_head", "kernel_init") if k in meta}
    network = {k: _network_field(meta, k) for k in NETWORK_FIELDS}
    return Config(**fields, **{k: v for k, v in network.items() if v is not None})


def probe_targets(path: str, requests: list[int], lane: int = 0) -> tuple[Config, Values, list[tuple[dict, str]]]:
    """What a probe pointed at ``path`` reads: a run folder's snapshots at ``requests`` of ``lane``
    (the run's configuration and values, ``run_config``) or one policy file (``requests`` empty;
    ``policy_config`` and that configuration's values).  Returns (config, values, [(label, file)]):
    label {run, lane, requests, eval_success[, source]} heads the probe's output line, file is
    the snapshot's path (``policy_params``).  SnapshotError names what is missing."""
    if os.path.isfile(path):
        if requests:
            raise SnapshotError(f"{path} is one policy file; request counts choose snapshots of a run folder")
        _, meta = read(path)
        if meta is None:
            raise SnapshotError(f"{path} is a run's snapshot file without meta; pass its run folder and request counts")
        config = policy_config(meta)
        label = {"run": os.path.basename(path), "lane": meta["lane"], "requests": meta["requests"],
                 "eval_success": meta["eval_success"], "source": meta["source"]}
        return config, config.values(), [(label, path)]
    config, values = run_config(path)
    if not requests:
        raise SnapshotError(f"{path} is a run folder: name the request counts of its snapshots")
    have = {(e["lane"], e["requests"]): e for e in entries(path)}
    missing = [r for r in requests if (lane, r) not in have]
    if missing:
        raise SnapshotError(f"{path} lane {lane} has no snapshot at {missing}; it has "
                            f"{sorted(r for (ln, r) in have if ln == lane)}")
    run = os.path.basename(os.path.normpath(path))
    return config, values, [({"run": run, "lane": lane, "requests": r, "eval_success": have[(lane, r)]["eval_success"]},
                             os.path.join(path, FOLDER, have[(lane, r)]["file"])) for r in requests]


def policy_params(path: str, config: Config):
    """(Q-network parameters, known set bool [19]) of the policy file or snapshot file at ``path``
    under ``config``'s network (``params_of``)."""
    arrays, _ = read(path)
    return params_of(arrays, config), np.asarray(arrays["known"], bool)


def fit_network(config: Config, info: dict) -> Config:
    """``config`` with the network fields (NETWORK_FIELDS) of the policy ``info`` describes
    (``start_info``, or a run folder's ``init_policy``) wherever ``config`` was not given them: an
    adaptation from a policy trained with another network (the shipped policies predate the
    default's shape and activation) takes that network; a field given explicitly stays, and
    ``choose`` refuses it where it does not fit."""
    if info.get("algo") != config.algo:  # another learner's policy: ``choose`` refuses it or, unchecked, its misfit
        return config
    given = config.given()
    fit = {f: v for f in NETWORK_FIELDS if f not in given
           and (v := _network_field(info, f)) is not None and v != getattr(config, f)}
    if not fit:
        return config
    try:
        return config.replace(**fit)
    except ValueError as e:
        raise SnapshotError(f"the --init policy's network ({', '.join(f'{k}={v!r}' for k, v in fit.items())}) "
                            f"does not fit this run: {e}") from None


def choose(init: str, config: Config, target: float | None, lane: int | None, unchecked: bool) -> tuple[str, dict]:
    """The file an adaptation run of ``config`` starts from, and what it is (SPEC 7b): ``init`` a
    policy file (.npz) or a run folder (then ``target`` success is required, and ``lane`` where the
    run has several lanes).  SnapshotError names what does not fit."""
    info = start_info(init, target, lane)
    if not unchecked:
        for f in MATCHED_FIELDS:
            if info.get(f) != getattr(config, f):
                raise SnapshotError(f"the --init policy is {f} {info.get(f)!r}, this run is {getattr(config, f)!r} "
                                    "(pass --init-unchecked to start from it anyway)")
        if not info["eval_success"] > 0:
            raise SnapshotError(f"the --init policy has unseen success {info['eval_success']}: an untrained start "
                                "(pass --init-unchecked to start from it anyway)")
    for f in NETWORK_FIELDS:
        trained = _network_field(info, f)
        if trained is not None and trained != getattr(config, f):
            raise SnapshotError(f"the --init policy was trained with {f}={trained!r}, this run has "
                                f"{getattr(config, f)!r}: its parameters do not fit (leave {f} unset to take the "
                                "policy's)")
    return info["file"], info


def start_info(init: str, target: float | None, lane: int | None) -> dict:
    """What ``init`` (a policy file, or a run folder's snapshot closest to ``target``) is: its file,
    algorithm, teacher, success and network fields."""
    if os.path.isfile(init):
        if target is not None or lane is not None:
            raise SnapshotError("--init-success and --init-lane choose a snapshot of a run folder; "
                                f"{init!r} is one policy file")
        _, meta = read(init)
        if meta is None:
            raise SnapshotError(f"{init!r} is a run's snapshot file without meta; pass its run folder "
                                "(with --init-success) or a policy file")
        info = {"file": os.path.abspath(init)} | meta
    elif not os.path.isdir(init):
        raise SnapshotError(f"--init {init!r}: no such file or folder" if not os.path.exists(init) else
                            f"--init {init!r} is neither a policy file nor a run folder")
    else:
        if target is None:
            raise SnapshotError(f"--init {init!r} is a run folder: choose its snapshot with --init-success "
                                "(the unseen success to match, in (0, 1])")
        entry = closest(init, target, lane)
        try:
            cfg = json.load(open(os.path.join(init, "config.json")))["config"]
        except (OSError, ValueError, KeyError) as e:
            raise SnapshotError(f"--init {init!r}: unreadable config.json ({type(e).__name__}: {e})") from None
        info = entry | {f: cfg.get(f) for f in MATCHED_FIELDS} | {f: _network_field(cfg, f) for f in NETWORK_FIELDS} | {
            "file": os.path.abspath(os.path.join(init, FOLDER, entry["file"])), "source": os.path.abspath(init)}
    return info


def load(learner, path: str, place=lambda x: x, reset=()):
    """``learner`` with every lane started from the policy at ``path``: parameters, target (a copy
    of them), known set and rho; its optimizer, replay and counters as they are (fresh), and so
    is rho where ``reset`` names it ("rho": the performance teacher's model starts as a fresh
    learner's, 0)."""
    data, _ = read(path)
    flat, treedef = jax.tree_util.tree_flatten_with_path(learner.params)
    leaves = []
    for p, leaf in flat:
        k = "params/" + jax.tree_util.keystr(p)
        if k not in data or data[k].shape != leaf.shape[1:]:
            raise SnapshotError(f"the --init policy {path!r} does not fit this network ({k})")
        leaves.append(jnp.broadcast_to(jnp.asarray(data[k]), leaf.shape))
    params = jax.tree_util.tree_unflatten(treedef, leaves)
    known = jnp.broadcast_to(jnp.asarray(data["known"]), learner.proto.known.shape)
    rho = learner.proto.rho if "rho" in reset else \
        jnp.broadcast_to(jnp.asarray(data["rho"], jnp.float32), learner.proto.rho.shape)
    return place(learner.replace(params=params, target=jax.tree.map(jnp.copy, params),
                                 proto=learner.proto.replace(known=known, rho=rho)))


def params_of(arrays: dict, config: Config):
    """The Q-network parameters of one snapshot's or policy file's ``arrays`` (``arrays_of``'s
    keys), as a parameter tree of ``config``'s network; SnapshotError where they do not fit it."""
    from . import network as N
    template = jax.eval_shape(lambda: N.init_params(jax.random.PRNGKey(0), N.for_config(config)))
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for path, leaf in flat:
        k = "params/" + jax.tree_util.keystr(path)
        if k not in arrays or arrays[k].shape != leaf.shape:
            raise SnapshotError(f"the snapshot does not fit this network ({k}; encoder {config.encoder})")
        leaves.append(jnp.asarray(arrays[k]))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def run_config(run_folder: str) -> tuple[Config, Values]:
    """The configuration and values of the run in ``run_folder``, as its config.json records them
    (the fields it predates take the value its run had: ``checkpoint.added_fields``); the one
    place a probe or a figure reads a run's settings.  SnapshotError names what is unreadable."""
    from . import checkpoint as CK
    path = os.path.join(run_folder, "config.json")
    try:
        with open(path) as f:
            saved = json.load(f)
        fields = saved["config"]
        config = Config(**(CK.added_fields(fields) | fields))
        values = Values.make(**saved["values"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SnapshotError(f"{run_folder!r}: not a run folder with a readable config.json ({type(e).__name__}: "
                            f"{e})") from None
    return config, values


def entry_params(run_folder: str, entry: dict, config: Config):
    """(Q-network parameters, known set bool [19]) of one snapshot ``entry`` (``entries``) of
    ``run_folder`` under ``config``'s network."""
    return policy_params(os.path.join(run_folder, FOLDER, entry["file"]), config)


def closest_over_lanes(runs: list[str], target: float) -> tuple[str, dict]:
    """(folder, snapshot entry) of any lane of the run folders ``runs`` whose unseen success is
    closest to ``target`` (ties: fewer requests, then the earlier folder)."""
    picks = [(run, closest(run, target, lane)) for run in runs for lane in sorted({e["lane"] for e in entries(run)})]
    return min(picks, key=lambda p: (abs(p[1]["eval_success"] - target), p[1]["requests"]))


def ship(runs: list[str], algo: str, teacher: str, target: float, max_gap: float, dest: str) -> tuple[dict, dict]:
    """Write the snapshot of ``runs`` (run folders of ``algo`` with ``teacher``, any lane) closest
    to unseen success ``target`` as the policy file ``dest``; returns (its entry, its meta).
    SnapshotError, with nothing written, where a folder is another learner's or no snapshot with
    success > 0 lies within ``max_gap`` of ``target``."""
    for run in runs:
        config, _ = run_config(run)
        if (config.algo, config.teacher) != (algo, teacher):
            raise SnapshotError(f"{run} is {config.algo} with the {config.teacher} teacher, not {algo} with the "
                                f"{teacher} teacher")
    run, entry = closest_over_lanes(runs, target)
    if not entry["eval_success"] > 0 or abs(entry["eval_success"] - target) > max_gap:
        best = max(e["eval_success"] for r in runs for e in entries(r))
        raise SnapshotError(f"no snapshot of {', '.join(runs)} is within {max_gap} of success {target} (closest "
                            f"{entry['eval_success']}, best {best}); nothing shipped")
    return entry, export(run, entry, dest)


def write_sums(folder: str):
    """SHA256SUMS in ``folder`` (the format of ``sha256sum``) over every .npz file in it."""
    lines = []
    for name in sorted(os.listdir(folder)):
        if name.endswith(".npz"):
            with open(os.path.join(folder, name), "rb") as f:
                lines.append(f"{hashlib.sha256(f.read()).hexdigest()}  {name}\n")
    with open(os.path.join(folder, "SHA256SUMS"), "w") as f:
        f.writelines(lines)
