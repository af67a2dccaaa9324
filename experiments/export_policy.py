"""Write one evaluated snapshot of a run folder as a portable policy file (SPEC 7b):

    python experiments/export_policy.py RUN_FOLDER --success 0.5 [--lane 0] --out policies/NAME.npz

The snapshot is the lane's one whose unseen success is closest to ``--success``.  The file holds
the parameters, known set and rho, and a meta record (algorithm, teacher, preset, network fields,
source run, lane, requests, unseen success) with a sha256 that ``--init`` checks."""
import argparse
import json
import sys

from ceil_jax import snapshots as SN


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="experiments/export_policy.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a run folder with evaluated snapshots (checkpoints/evals)")
    ap.add_argument("--success", type=float, required=True, help="the unseen success to match, in (0, 1]")
    ap.add_argument("--lane", type=int, default=None, help="the seed (lane); required where the run has several")
    ap.add_argument("--out", required=True, help="the policy file to write (.npz)")
    args = ap.parse_args(argv)
    if not 0.0 < args.success <= 1.0:
        print(f"error: --success must lie in (0, 1], got {args.success}", file=sys.stderr)
        return 2
    try:
        entry = SN.closest(args.run, args.success, args.lane)
        meta = SN.export(args.run, entry, args.out)
    except (SN.SnapshotError, OSError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"file": args.out} | meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
