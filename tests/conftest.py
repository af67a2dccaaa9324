import os
import tempfile

# Set before JAX is imported by any test module.  The T* table is computed once per session, in a
# fresh temporary folder so that nothing from an earlier run is trusted.
#
# JAX's persistent compilation cache is NOT used in tests: in four of six fresh-clone suites
# (sessions 3 and 4) the pytest process died inside XLA while serialising an executable into it
# (segfault or abort in jax's compilation_cache.put_executable_and_time, in different tests each
# time), and no run without the persistent cache has crashed.  Programs are still shared within
# the process by jit's own cache and by training.make_train's program cache.
_session_cache = tempfile.mkdtemp(prefix="ceil_jax_test_cache_")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
os.environ.setdefault("CEIL_JAX_CACHE_DIR", _session_cache)
# The suite's time is mostly XLA compiling small programs that then run for milliseconds, so the
# tests compile without LLVM's optimisation passes (XLA_FLAGS, read when JAX's CPU backend
# starts).  It changes code generation only, not the programs' semantics; the runs and benchmarks
# outside the tests keep XLA's default level.  Set CEIL_JAX_TEST_XLA_OPT to keep the default.
if not os.environ.get("CEIL_JAX_TEST_XLA_OPT"):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs(request):
    """Drop every compiled program after each test module.  A full suite compiles thousands of
    XLA executables in one process; two fresh-clone suites segfaulted inside XLA's compiler at
    the same test, 40% of the way through, which fits the process running out of memory maps
    (vm.max_map_count is 65,530 here).  Clearing between modules only costs recompiles.  A module
    that sets ``KEEP_PROGRAMS_FOR_NEXT_MODULE = True`` hands its programs to the next module in
    collection order (test_train.py to test_train_cli.py, whose CLI runs are the same programs)."""
    yield
    if getattr(request.module, "KEEP_PROGRAMS_FOR_NEXT_MODULE", False):
        return
    import jax

    from ceil_jax import heldout, training

    training._build.cache_clear()
    heldout._collector.cache_clear()
    training._evaluation.cache_clear()
    jax.clear_caches()
