"""Issue 22, item 3: the shipped policies.  From each performance-teacher run folder (ceil, ahil,
hil; ``research/queue.sh`` writes them under runs/), the evaluated snapshot closest to one common
unseen success, over all its lanes, written as a policy file under policies/
(``snapshots.ship``):

    python experiments/ship_policies.py --success 0.5 [--algos hil,ceil]

One JSON line per policy (its file, source, lane, requests and success; the gap to the target);
``SHA256SUMS`` in that folder is rewritten over every policy file in it (``sha256sum -c
SHA256SUMS`` checks them; each file also holds a digest of its own arrays and meta).
"""
import argparse
import json
import os
import sys

from ceil_jax import snapshots as SN

RUNS = {"ceil": tuple(f"runs/scratch_perf_ceil_s{s}" for s in range(4)),  # one seed per folder (--first-seed)
        "ahil": tuple(f"runs/scratch_perf_ahil_s{s}" for s in range(4)),
        "hil": ("runs/scratch_perf_hil", "runs/scratch_perf_hil_s2", "runs/scratch_perf_hil_s3")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="experiments/ship_policies.py", description=__doc__.split("\n\n")[0])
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
            entry, meta = SN.ship(runs, algo, "performance", args.success, args.max_gap,
                                  os.path.join(args.out, f"{algo}_performance.npz"))
        except (SN.SnapshotError, OSError, KeyError) as e:
            print(f"error: {algo}: {e}", file=sys.stderr)
            failed = True
            continue
        print(json.dumps({"algo": algo, "gap": round(entry["eval_success"] - args.success, 4)} | meta), flush=True)
    SN.write_sums(args.out)
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
