"""What each run reached, per seed, as markdown tables (read from the run folders' metrics.csv):

    python experiments/run_table.py research/runs/scratch_perf_ceil_s0 research/runs/scratch_perf_hil

final and best unseen success, requests to 50% and 70%, and at the last evaluation point the
requests and cost per episode, live accuracy, evaluative share, utterance-level fractions and rho
of every task of the main task's tree (``ceil_jax.tables``)."""
import argparse
import sys

from ceil_jax import plotting as PL
from ceil_jax import tables as TB


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="run folders (config.json and metrics.csv)")
    args = ap.parse_args(argv)
    try:
        text = TB.markdown([PL.load(f) for f in args.folders])
    except ValueError as e:  # a folder that is not a run, or two folders holding one experiment's seed
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
