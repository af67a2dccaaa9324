"""Train CEIL or a baseline: ``python experiments/run.py --algo ceil --seeds 4`` (see --help).

Thin wrapper: the logic lives in ``ceil_jax.experiment``."""
import sys

from ceil_jax.experiment import main

if __name__ == "__main__":
    sys.exit(main())
