"""Issue 22, item 3: the shipped policies.  From each performance-teacher run folder (ceil, ahil,
hil; ``research/queue.sh`` writes them under runs/), the evaluated snapshot closest to one common
unseen success, over all its lanes, written as a policy file under policies/:

    python research/ship_policies.py --success 0.5 [--algos hil,ceil]

One JSON line per policy (its file, source, lane, requests and success; the gap to the target).
"""
import argparse
import json
import os
import sys

from ceil_jax import snapshots as SN

RUNS = {"ceil": "runs/scratch_perf_ceil", "ahil": "runs/scratch_perf_ahil", "hil": "runs/scratch_perf_hil"}


def closest_over_lanes(run: str, target: float) -> dict:
    """The snapshot of any lane whose success is closest to ``target`` (ties: the earlier)."""
    lanes = sorted({e["lane"] for e in SN.entries(run)})
    picks = [SN.closest(run, target, lane) for lane in lanes]
    return min(picks, key=lambda e: (abs(e["eval_success"] - target), e["requests"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--success", type=float, required=True, help="the common unseen success, in (0, 1]")
    ap.add_argument("--out", default="policies", help="folder of the policy files")
    ap.add_argument("--algos", default=",".join(RUNS), help=f"comma-separated, of {', '.join(RUNS)} (default: all)")
    args = ap.parse_args(argv)
    algos = args.algos.split(",")
    if not algos or set(algos) - set(RUNS):
        ap.error(f"--algos takes a comma-separated list of {', '.join(RUNS)}, got {args.algos!r}")
    os.makedirs(args.out, exist_ok=True)
    for algo in algos:
        run = RUNS[algo]
        try:
            cfg = json.load(open(os.path.join(run, "config.json")))["config"]
            if (cfg["algo"], cfg["teacher"]) != (algo, "performance"):
                raise SN.SnapshotError(f"{run} is {cfg['algo']} with the {cfg['teacher']} teacher, not {algo} with "
                                       "the performance teacher")
            entry = closest_over_lanes(run, args.success)
            meta = SN.export(run, entry, os.path.join(args.out, f"{algo}_performance.npz"))
        except (SN.SnapshotError, OSError, KeyError) as e:
            print(f"error: {algo}: {e}", file=sys.stderr)
            return 2
        print(json.dumps({"algo": algo, "gap": round(entry["eval_success"] - args.success, 4)} | meta), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
