import os

# Tests run on the CPU; keep XLA from grabbing both cores per process when pytest-xdist is absent.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
