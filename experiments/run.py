"""Train CEIL or a baseline: ``python experiments/run.py --algo ceil --seeds 4`` (see --help).

Thin wrapper: the logic lives in ``ceil_jax.experiment``."""
import os
import sys


def _host_devices(argv):
    """``--host-devices N`` (or ``--host-devices=N``) reaches JAX through CEIL_JAX_HOST_DEVICES,
    read when ceil_jax is imported, before JAX's CPU backend starts."""
    for i, a in enumerate(argv):
        if a == "--host-devices" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--host-devices="):
            return a.split("=", 1)[1]
    return None


_n = _host_devices(sys.argv[1:])
if _n is not None:
    if not (_n.strip().isdigit() and int(_n) > 0):
        print(f"error: --host-devices must be a positive integer, got {_n!r}", file=sys.stderr)
        sys.exit(2)
    os.environ["CEIL_JAX_HOST_DEVICES"] = _n.strip()

from ceil_jax.experiment import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
