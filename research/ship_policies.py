"""Issue 22, item 3: the shipped policies.  From each performance-teacher run folder (ceil, ahil,
hil; ``research/queue.sh`` writes them under runs/), the evaluated snapshot closest to one common
unseen success, over all its lanes, written as a policy file under policies/:

    python research/ship_policies.py --success 0.5 [--algos hil,ceil]

One JSON line per policy (its file, source, lane, requests and success; the gap to the target);
``SHA256SUMS`` in that folder is rewritten over every policy file in it (``sha256sum -c
SHA256SUMS`` checks them; each file also holds a digest of its own arrays and meta).
"""
import argparse
import hashlib
import json
import os
import sys

from ceil_jax import snapshots as SN

RUNS = {"ceil": tuple(f"runs/scratch_perf_ceil_s{s}" for s in range(4)),  # one seed per folder (--first-seed)
        "ahil": tuple(f"runs/scratch_perf_ahil_s{s}" for s in range(4)),
        "hil": ("runs/scratch_perf_hil", "runs/scratch_perf_hil_s2", "runs/scratch_perf_hil_s3")}


def closest_over_lanes(runs: list[str], target: float) -> tuple[str, dict]:
    """(folder, snapshot) of any lane of ``runs`` whose success is closest to ``target`` (ties:
    the earlier, then the first folder)."""
    picks = [(run, SN.closest(run, target, lane)) for run in runs for lane in sorted({e["lane"] for e in SN.entries(run)})]
    return min(picks, key=lambda p: (abs(p[1]["eval_success"] - target), p[1]["requests"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--success", type=float, required=True, help="the common unseen success, in (0, 1]")
    ap.add_argument("--out", default="policies", help="folder of the policy files")
    ap.add_argument("--algos", default=",".join(RUNS), help=f"comma-separated, of {', '.join(RUNS)} (default: all)")
    ap.add_argument("--max-gap", type=float, default=0.1,
                    help="refuse a learner whose closest snapshot is further than this from --success (default 0.1)")
    args = ap.parse_args(argv)
    algos = args.algos.split(",")
    if not algos or set(algos) - set(RUNS):
        ap.error(f"--algos takes a comma-separated list of {', '.join(RUNS)}, got {args.algos!r}")
    os.makedirs(args.out, exist_ok=True)
    failed = False
    for algo in algos:
        runs = [r for r in RUNS[algo] if os.path.exists(r)]
        try:
            if not runs:
                raise SN.SnapshotError(f"none of {', '.join(RUNS[algo])} exists yet")
            for run in runs:
                cfg = json.load(open(os.path.join(run, "config.json")))["config"]
                if (cfg["algo"], cfg["teacher"]) != (algo, "performance"):
                    raise SN.SnapshotError(f"{run} is {cfg['algo']} with the {cfg['teacher']} teacher, not {algo} "
                                           "with the performance teacher")
            run, entry = closest_over_lanes(runs, args.success)
            if not entry["eval_success"] > 0 or abs(entry["eval_success"] - args.success) > args.max_gap:
                best = max((e["eval_success"] for r in runs for e in SN.entries(r)), default=0.0)
                raise SN.SnapshotError(f"no snapshot of {', '.join(runs)} is within {args.max_gap} of success "
                                       f"{args.success} (closest {entry['eval_success']}, best {best}); nothing shipped")
            meta = SN.export(run, entry, os.path.join(args.out, f"{algo}_performance.npz"))
        except (SN.SnapshotError, OSError, KeyError) as e:
            print(f"error: {algo}: {e}", file=sys.stderr)
            failed = True
            continue
        print(json.dumps({"algo": algo, "gap": round(entry["eval_success"] - args.success, 4)} | meta), flush=True)
    write_sums(args.out)
    return 2 if failed else 0


def write_sums(folder: str):
    """SHA256SUMS (the format of ``sha256sum``) over every .npz file in ``folder``."""
    lines = [f"{hashlib.sha256(open(os.path.join(folder, f), 'rb').read()).hexdigest()}  {f}\n"
             for f in sorted(os.listdir(folder)) if f.endswith(".npz")]
    with open(os.path.join(folder, "SHA256SUMS"), "w") as fh:
        fh.writelines(lines)


if __name__ == "__main__":
    sys.exit(main())
