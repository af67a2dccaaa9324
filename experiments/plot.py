"""Compare run folders: ``python experiments/plot.py RUN_FOLDER... --out figures``.

Draws, as PNGs in --out, for each (setting, task, teacher) of the folders:
  success_<setting>_<task>_<teacher>.png  success on unseen layouts vs requests, one line per run
                                          (mean over its seeds, band min-max), labelled with the
                                          algorithm and its non-default choices; fil and frl runs
                                          appear in every teacher's panel (they have no teacher
                                          that matters, SPEC 7b);
  levels_<setting>_<task>_<teacher>.png   the fraction of utterances at levels I-IV between
                                          evaluation points, one panel per run (Fig. 4).
``experiments/figures.sh`` regenerates the committed figures from the committed folders.
"""
import argparse
import sys

from ceil_jax import plotting as PL


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders written by experiments/run.py")
    ap.add_argument("--out", default="figures")
    ap.add_argument("--name", default=None,
                    help="lead every file name with NAME_ (a figure of variants, named for the question it answers)")
    ap.add_argument("--labels", choices=("recipe", "algorithm"), default="recipe",
                    help="legend entries: the algorithm and what differs from today's defaults (the parts every "
                         "run shares said once in the title), or the algorithm alone (with --note naming the recipe)")
    ap.add_argument("--note", default=None, help="text added to every title (e.g. the runs' recipe)")
    args = ap.parse_args(argv)
    if args.name is not None and not args.name.replace("_", "").replace("-", "").isalnum():
        print(f"error: --name must be letters, digits, '_' or '-', got {args.name!r}", file=sys.stderr)
        return 2
    try:
        written = PL.comparison_figures(args.runs, args.out, args.name, args.labels, args.note)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for p in written:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
