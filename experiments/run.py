"""Train CEIL or a baseline: ``python experiments/run.py --algo ceil --seeds 4`` (see --help).

Thin wrapper: the logic lives in ``ceil_jax.experiment``."""
import importlib
import os
import sys


def _option(argv, name):
    """The value of ``--name V`` (or ``--name=V``) in ``argv``, or None."""
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None


# Options that must reach JAX before its backend starts go through environment variables read
# when ceil_jax is imported: --host-devices (CEIL_JAX_HOST_DEVICES) and the processes of a
# multi-process run (CEIL_JAX_COORDINATOR, _NUM_PROCESSES, _PROCESS_ID; checked there).
_n = _option(sys.argv[1:], "--host-devices")
if _n is not None:
    if not (_n.strip().isdigit() and int(_n) > 0):
        print(f"error: --host-devices must be a positive integer, got {_n!r}", file=sys.stderr)
        sys.exit(2)
    os.environ["CEIL_JAX_HOST_DEVICES"] = _n.strip()
for _flag, _env in (("--coordinator", "CEIL_JAX_COORDINATOR"), ("--num-processes", "CEIL_JAX_NUM_PROCESSES"),
                    ("--process-id", "CEIL_JAX_PROCESS_ID")):
    if _option(sys.argv[1:], _flag) is not None:
        os.environ[_env] = _option(sys.argv[1:], _flag).strip()

try:
    importlib.import_module("ceil_jax")  # (starts jax.distributed when asked)
except ValueError as e:  # the processes' variables are incomplete or out of range
    print(f"error: {e}", file=sys.stderr)
    sys.exit(2)

from ceil_jax.experiment import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
