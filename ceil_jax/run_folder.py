"""A run folder (docs/usage.md): config.json and the checks that a --resume or --extend matches
it, metrics.csv, summary.json, the versions and CPU a run was made with.  A run folder holds
config.json, metrics.csv, summary.json, curves.png, levels.png and checkpoints/ (full resumable
states in ``checkpoints/state``, light per-evaluation policy snapshots in ``checkpoints/evals``)."""
from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
from importlib import metadata

import jax
import numpy as np

from . import checkpoint as CK
from . import devices as DV
from . import driver as DR
from . import training as TR
from .config import Config, Values, same_float32


class RunError(Exception):
    """A user error: printed as one line, exit status 2, nothing on disk touched."""


METRIC_COLUMNS = ("seed",) + tuple(c for c in TR.metric_columns() if c != "lane")


def _value_differences(saved: dict, values: Values) -> dict:
    """{name: (saved, given)} of the values a saved run names that differ, as float32, from
    ``values`` (a value it predates is not compared; a file written before values were printed as
    decimals holds float32 noise, the same float32)."""
    now = values.as_dict()
    return {k: (v, now.get(k)) for k, v in (saved.get("values") or {}).items() if not same_float32(v, now.get(k))}


def _same_setting(name: str, saved, given) -> bool:
    """A run setting of config.json against the one given (a sweep's values as float32)."""
    if name == "sweep" and saved and given:
        return saved.get("name") == given.get("name") and len(saved["values"]) == len(given["values"]) and \
            all(same_float32(a, b) for a, b in zip(saved["values"], given["values"]))
    return saved == given


def lane_variant(sweep: dict | None, lane: int, seeds: int) -> str:
    """The sweep label ("NAME=V") of a lane, "" without a sweep."""
    return f"{sweep['name']}={sweep['values'][lane // seeds]:g}" if sweep else ""


def extension(src: str, config: Config, values: Values, opts: dict) -> dict:
    """What ``--extend SRC`` continues: {'folder', 'budget'} of a finished scratch run folder whose
    arguments are this run's but for a smaller budget; RunError otherwise (before anything is
    built).  Only a schedule that does not depend on the budget can be extended: beta constant
    (``beta_decay`` is a fraction of the budget), frl's epsilon constant."""
    if not os.path.exists(os.path.join(src, "config.json")):
        raise RunError(f"--extend: {src!r} holds no run (no config.json)")
    if not os.path.exists(os.path.join(src, "summary.json")):
        raise RunError(f"--extend: the run in {src!r} has not finished (no summary.json); finish it with --resume")
    try:
        with open(os.path.join(src, "config.json")) as f:
            saved = json.load(f)
        old = saved["config"]["budget"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RunError(f"--extend: {src!r}: config.json is unreadable ({type(e).__name__}: {e})") from None
    diff = CK.config_differences(saved["config"], config, ignore=CK.RESUME_FREE)
    diff.pop("budget", None)
    diff |= _value_differences(saved, values)
    for k, default in (("setting", "scratch"), ("sweep", None), ("key", 0), ("first_seed", 0)):
        if not _same_setting(k, saved.get(k, default), opts[k]):
            diff[k] = (saved.get(k, default), opts[k])
    if diff:
        said = "; ".join(f"{k} {a!r} there, {b!r} here" for k, (a, b) in list(diff.items())[:4])
        raise RunError(f"--extend: the arguments differ from the run in {src!r} ({said}); give its arguments "
                       "(see its config.json) with a larger --budget")
    if not isinstance(old, int) or config.budget <= old:
        raise RunError(f"--extend: --budget {config.budget:,} must exceed the budget of the run in {src!r} "
                       f"({old:,} requests)")
    if config.beta_end != config.beta:
        raise RunError(f"--extend: beta decays from {config.beta} to {config.beta_end} over a fraction of the "
                       "budget, so a larger budget changes the schedule the run already followed; only a "
                       "constant beta can be extended")
    if config.algo == "frl" and config.frl_eps_end != config.frl_eps_start:
        raise RunError("--extend: frl's epsilon decays over a fraction of the budget, so a larger budget changes "
                       "the schedule the run already followed; frl cannot be extended")
    if os.path.abspath(src) == os.path.abspath(opts["out"]):
        raise RunError("--extend: --out must be a new folder (the extended run is left as it is)")
    note = cpu_note(saved.get("versions") or {}, versions())
    if note and DV.writes():
        print(note, file=sys.stderr)
    return {"folder": src, "budget": old}


VECTOR_ISAS = ("avx512f", "avx2", "avx", "sse4_2")  # x86 vector extensions, widest first


def cpu_of(cpuinfo: str) -> dict:
    """What /proc/cpuinfo's text says of the CPU: {"cpu": model name, "cpu_id": "vendor
    family/model/stepping", "cpu_vector_isa": the widest of VECTOR_ISAS it has} (None for what it
    does not say).  A run's float32 rounding, and with it its trajectory, can differ between CPUs."""
    first = {}
    for line in cpuinfo.splitlines():
        k, _, v = line.partition(":")
        first.setdefault(k.strip(), v.strip())
    parts = [first.get(k) for k in ("cpu family", "model", "stepping")]
    ident = f"{first.get('vendor_id') or '?'} {'/'.join(parts)}" if all(parts) else None
    flags = set((first.get("flags") or "").split())
    return {"cpu": first.get("model name") or None, "cpu_id": ident,
            "cpu_vector_isa": next((isa for isa in VECTOR_ISAS if isa in flags), None)}


def cpu_note(saved: dict, now: dict) -> str | None:
    """One line when a run written on one CPU (``saved``: its config.json's versions) continues on
    another (``now``; compared by ``cpu_id``, or by ``cpu_vector_isa`` where either lacks one): it
    goes on, but not bit for bit as it would have there.  None when they agree or do not say."""
    for key in ("cpu_id", "cpu_vector_isa"):
        a, b = saved.get(key), now.get(key)
        if a and b:
            if a == b:
                return None
            return (f"note: this run was started on another CPU ({saved.get('cpu')}, {saved.get('cpu_id')}, "
                    f"{saved.get('cpu_vector_isa')}) than this one ({now.get('cpu')}, {now.get('cpu_id')}, "
                    f"{now.get('cpu_vector_isa')}): from here it is not bit for bit the run it would have been there")
    return None


def versions() -> dict:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = cpu_of(f.read())
    except OSError:
        cpu = {"cpu": platform.processor() or None, "cpu_id": None, "cpu_vector_isa": None}
    out = {"python": sys.version.split()[0], "platform": platform.platform(), "machine": platform.machine(),
           "cpus": os.cpu_count(), **cpu, "device": str(jax.devices()[0])}
    for pkg in ("ceil_jax", "jax", "jaxlib", "flax", "optax", "chex", "orbax-checkpoint", "numpy", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    out["ceil_jax_commit"] = source_commit()
    return out


def source_commit() -> str | None:
    """The git commit of the checkout this package is imported from, with "+dirty" where its
    ``ceil_jax/`` differs from that commit; None outside a git checkout (an installed wheel) or
    without git."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--", "ceil_jax"], capture_output=True,
                               text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


# --- outputs ------------------------------------------------------------------------------------

def write_metrics(out: str, rows: list[dict], sweep: dict | None = None, seeds: int | None = None,
                  first_seed: int = 0):
    """metrics.csv: METRIC_COLUMNS (the seed is ``first_seed`` + the lane), or for a sweep of
    ``seeds`` seeds per value the seed within its value and a 'sweep' column ("NAME=V") after it."""
    path = os.path.join(out, "metrics.csv")
    tmp = path + ".tmp"
    columns = METRIC_COLUMNS if not sweep else ("seed", "sweep") + METRIC_COLUMNS[1:]
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for r in rows:
            # .get: rows of a run resumed from before a column existed leave it empty
            lane = {"seed": first_seed + r["lane"]} if not sweep else {"seed": first_seed + r["lane"] % seeds,
                                                          "sweep": lane_variant(sweep, r["lane"], seeds)}
            w.writerow(lane | {k: r.get(k, "") for k in columns if k not in ("seed", "sweep")})
    os.replace(tmp, path)


def summary(run: DR.Run, compile_s: float, sweep: dict | None = None) -> dict:
    lanes = run.lanes
    per = [[r for r in run.rows if r["lane"] == l] for l in range(lanes)]
    final = [p[-1]["eval_success"] for p in per if p]
    best = [max(r["eval_success"] for r in p) for p in per if p]

    def reach(rate):
        out = []
        for p in per:
            hit = [r["requests"] for r in p if r["eval_success"] >= rate]
            out.append(hit[0] if hit else None)
        return out

    wall = run.counters["wall_s"]
    requests = DV.host(run.learner.proto.requests)
    total_req = float(requests.sum())
    stat = lambda xs: {"mean": float(np.mean(xs)), "std": float(np.std(xs)), "min": float(np.min(xs)),  # noqa: E731
                       "max": float(np.max(xs)), "per_seed": [float(x) for x in xs]} if xs else None
    updates = DV.host(run.learner.updates).astype(int)
    return {"final_success": stat(final), "best_success": stat(best),
            # success at request 0: for an adaptation run, how well its start transfers
            "start_success": stat([p[0]["eval_success"] for p in per if p and p[0]["requests"] == 0]),
            "requests_to_50": reach(0.5),
            "requests_to_70": reach(0.7), "compile_s": compile_s, "run_s": wall,
            "requests_per_s": total_req / wall if wall > 0 else None,
            "micro_steps_per_s": float(run.counters["tot_stats"][:, TR.STAT_NAMES.index("micro_steps")].sum()) / wall if wall > 0 else None,
            "updates": run.counters["updates"], "updates_per_seed": updates.tolist(),
            "target_copies_per_seed": (updates // run.config.target_every).tolist(),
            "requests": requests.tolist(),
            "sweep": None if not sweep else _sweep_summary(sweep, per, run.config.seeds, stat)}


def _sweep_summary(sweep: dict, per: list, seeds: int, stat) -> dict:
    """Final and best success and requests to 50% / 70% of each swept value's seeds."""
    out = {"name": sweep["name"], "values": sweep["values"], "per_value": {}}
    for i, v in enumerate(sweep["values"]):
        mine = [p for p in per[i * seeds:(i + 1) * seeds] if p]
        reach = lambda rate: [next((r["requests"] for r in p if r["eval_success"] >= rate), None)  # noqa: E731
                              for p in mine]
        out["per_value"][f"{sweep['name']}={v:g}"] = {
            "final_success": stat([p[-1]["eval_success"] for p in mine]),
            "best_success": stat([max(r["eval_success"] for r in p) for p in mine]),
            "requests_to_50": reach(0.5), "requests_to_70": reach(0.7)}
    return out


# --- the run --------------------------------------------------------------------------------------

def _per_seed(requests) -> str:
    """Requests per seed as a line says them: one count where the seeds agree, else min-max."""
    lo, hi = int(min(requests)), int(max(requests))
    return f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"


def check_resume(out: str, config: Config, values: Values, opts: dict) -> str | None:
    """That --resume can continue the run folder ``out`` with these arguments: it holds a run,
    made with the same configuration, values and run settings, not complete, with a checkpoint.
    A field of ``CK.RESUME_FREE`` may differ: the run goes on under the value given.  Returns the
    notes (one line each) on such a field and on a CPU other than the run's (``cpu_note``), or None;
    RunError otherwise."""
    extend_hint = f"pass --extend {out} with a larger --budget and a new --out"
    if not os.path.exists(os.path.join(out, "config.json")):
        raise RunError(f"--resume: {out!r} holds no run (no config.json)")
    saved = json.load(open(os.path.join(out, "config.json")))
    diff = CK.config_differences(saved["config"], config, ignore=CK.RESUME_FREE)
    diff |= _value_differences(saved, values)
    for k, default in (("sweep", None), ("key", 0), ("first_seed", 0), ("extend", None)):  # (a run from before a field: its default)
        if not _same_setting(k, saved.get(k, default), opts[k]):
            diff[k] = (saved.get(k, default), opts[k])
    if diff:
        said = "; ".join(f"{k} {a!r} there, {b!r} here" for k, (a, b) in list(diff.items())[:4])
        hint = f"; to continue a finished run to a larger --budget, {extend_hint}" if "budget" in diff else ""
        raise RunError(f"--resume: the arguments differ from the run in {out!r} ({said}); "
                       f"resume with the same arguments (see its config.json){hint}")
    if os.path.exists(os.path.join(out, "summary.json")):
        raise RunError(f"--resume: the run in {out!r} is complete (it has a summary.json): nothing to resume; "
                       f"to train it further, {extend_hint}")
    ckdir = os.path.join(out, "checkpoints", "state")
    if not CK.steps(ckdir):
        raise RunError(f"--resume: no checkpoint in {ckdir!r}")
    notes = free_notes(saved["config"], config) + [cpu_note(saved.get("versions") or {}, versions())]
    return "\n".join(n for n in notes if n) or None


def free_notes(saved: dict, config: Config) -> list[str]:
    """One line per field of ``CK.RESUME_FREE`` where a saved configuration and ``config`` differ."""
    return [f"note: {k} {a!r} when the run was written, {b!r} from here (it changes no lane's values)"
            for k, (a, b) in CK.config_differences(saved, config).items() if k in CK.RESUME_FREE]


def write_config(out: str, config: Config, values: Values, opts: dict, init_info: dict | None,
                 extend: dict | None):
    """config.json of a new run folder: the configuration, its values as written, the run's
    settings (``cli.build``'s options), the policy it starts from, the run it extends, the
    versions and the command line."""
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump({"config": CK.config_dict(config),
                   "values": values.as_dict(), "sweep": opts["sweep"],
                   "setting": opts["setting"], "key": opts["key"], "first_seed": opts["first_seed"],
                   "checkpoint_every": opts["checkpoint_every"],
                   "init": opts["init"], "init_success": opts["init_success"], "init_lane": opts["init_lane"],
                   "init_unchecked": opts["init_unchecked"], "init_reset": list(opts["init_reset"]),
                   "init_policy": init_info,
                   "extend": opts["extend"], "extended_from": extend,
                   "versions": versions(), "argv": sys.argv}, f, indent=2)
