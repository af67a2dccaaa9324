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
# Not set here: XLA_FLAGS=--xla_backend_optimization_level=0 compiled the trainer ~40% faster, but
# one fresh-clone run with it crashed (segfault) inside JAX's persistent-cache write of the
# vmapped sweep program, so the tests compile with XLA's defaults.
