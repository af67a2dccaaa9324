import os
import tempfile

# Set before JAX is imported by any test module.  Identical programs compiled by different tests
# (and by the CLI subprocesses they start) are read back from a per-session persistent cache,
# and the T* table is computed once per session; both live in a fresh temporary folder so that
# nothing from an earlier run is trusted.
_session_cache = tempfile.mkdtemp(prefix="ceil_jax_test_cache_")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(_session_cache, "xla"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("CEIL_JAX_CACHE_DIR", _session_cache)
# XLA_FLAGS=--xla_backend_optimization_level=0 compiled the trainer ~40% faster (pytest 9.0 instead
# of 11.0 minutes in one fresh-clone run); it is not set here because it has not been verified
# since the sweep test's cache crash (see test_train.py) was worked around.
