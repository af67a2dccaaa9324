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
# tests compile without LLVM's optimisation passes and with XLA:CPU's older (non-MLIR) fusion
# emitters (XLA_FLAGS, read when JAX's CPU backend starts): the tiny ceil trainer's act and update
# compiled in ~0.7x and ~0.55x the time with the emitters off, and ran as fast.  Both change code
# generation only, not the programs' semantics; the runs and benchmarks outside the tests keep
# XLA's defaults.  Set CEIL_JAX_TEST_XLA_OPT to keep the defaults in the tests too.
TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
_USER_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")
if not os.environ.get("CEIL_JAX_TEST_XLA_OPT"):
    _flags = os.environ.get("XLA_FLAGS", "")  # xdist's workers inherit the controller's
    os.environ["XLA_FLAGS"] = " ".join([_flags] + [f for f in TEST_XLA_FLAGS if f.split("=")[0] not in _flags]).strip()

import subprocess  # noqa: E402
import sys  # noqa: E402

import pytest  # noqa: E402


def pytest_configure(config):
    """On a whole-suite run (``pytest`` with its configured test paths), in the controller before
    the workers start: the T* tables of the train and shifted layouts (1,000 expert episodes per
    task each, oracle.expert_lengths) are computed once, in two subprocesses side by side at XLA's
    default flags, into the session's cache folder, from which every worker (and test_devices'
    subprocess) loads them.  At the tests' flags one table took ~47 s, since its expert rollouts
    run rather than compile; at the defaults ~15-20 s.  Without this each worker computed the
    tables it needed itself.  The tables are step counts averaged in NumPy: the same under any
    flags."""
    if hasattr(config, "workerinput") or getattr(config, "args_source", None) != pytest.Config.ArgsSource.TESTPATHS:
        return
    env = dict(os.environ, XLA_FLAGS=_USER_XLA_FLAGS)
    procs = [subprocess.Popen([sys.executable, "-c", f"from ceil_jax import oracle as O, world as W; O.t_star({p})"],
                              env=env) for p in ("", "W.LayoutParams.shifted()")]
    for proc in procs:
        if proc.wait(timeout=1800) != 0:
            raise RuntimeError("computing the T* tables before the test workers start failed (see above)")


def _map_count() -> int | None:
    """Memory maps of this process (Linux), or None where it cannot be read."""
    try:
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)
    except OSError:
        return None


def _map_limit() -> int:
    """Clear compiled programs once the process holds a quarter of the kernel's map limit."""
    try:
        with open("/proc/sys/vm/max_map_count") as fh:
            return int(fh.read()) // 4
    except (OSError, ValueError):
        return 16_000


_MAP_LIMIT = _map_limit()
_CLEARS = []  # (module, maps before clearing) of every clear


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs(request):
    """Drop every compiled program after a module once the process holds many memory maps.  A
    full suite compiles thousands of XLA executables in one process; two fresh-clone suites
    segfaulted inside XLA's compiler at the same test, 40% of the way through, which fits the
    process running out of memory maps (vm.max_map_count was 65,530 there).  Programs (the
    trainers of ``training.make_train``, evaluators, held-out collectors, jit's caches) are
    otherwise shared by every module that builds the same configuration, whatever the order the
    modules run in; clearing only costs recompiles.  Where the map count cannot be read, every
    module clears."""
    yield
    maps = _map_count()
    if maps is not None and maps < _MAP_LIMIT:
        return
    import jax

    from ceil_jax import heldout, training

    training._build.cache_clear()
    heldout._collector.cache_clear()
    training._evaluation.cache_clear()
    jax.clear_caches()
    _CLEARS.append((request.module.__name__, maps))


# The suite runs in two pytest-xdist worker processes (pyproject.toml: ``-n 2 --dist loadgroup``):
# XLA's compiler, which is most of the suite's time, kept ~1.3 of the 2 cores busy in one
# process.  Each worker compiles its own programs, so the modules that share compiled trainers
# (the tiny configurations of train_helpers.py and cli_helpers.py, the ``pretrained`` run folder)
# form one group that runs in one worker; every other module is a group of its own, so the tests
# of a module (which share their protocol's programs) stay together too.
TRAINER_MODULES = {"test_train", "test_driver_schedule", "test_cli_runs", "test_cli_refusals", "test_cli_options",
                   "test_plotting", "test_tables"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rpartition(".")[2]
        item.add_marker(pytest.mark.xdist_group("trainer" if module in TRAINER_MODULES else module))


def pytest_sessionfinish(session):
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: its clears go back to the controller
        workeroutput["ceil_jax_clears"] = [m for m, _ in _CLEARS]
        workeroutput["ceil_jax_maps"] = _map_count()


_WORKER_CLEARS = {}  # in the xdist controller: worker id -> (modules cleared after, maps at its end)


@pytest.hookimpl(optionalhook=True)  # an xdist hook (absent with -p no:xdist)
def pytest_testnodedown(node, error):
    out = getattr(node, "workeroutput", {})
    if "ceil_jax_clears" in out:
        _WORKER_CLEARS[out.get("workerid", node.gateway.id)] = (out["ceil_jax_clears"], out["ceil_jax_maps"])


def pytest_terminal_summary(terminalreporter):
    processes = _WORKER_CLEARS or {"main": ([m for m, _ in _CLEARS], _map_count())}
    for name, (modules, maps) in sorted(processes.items()):
        terminalreporter.write_line(f"{name}: compiled programs cleared after {len(modules)} module(s) (limit "
                                    f"{_MAP_LIMIT:,} memory maps; now {maps}): {', '.join(modules) or 'none'}")


@pytest.fixture(scope="session")
def pretrained(tmp_path_factory):
    """A tiny ceil run folder (96 requests, evaluated at 0, 48 and 96), shared by the modules that
    resume, adapt from or refuse to touch it (test_cli_runs.py, test_cli_refusals.py)."""
    from cli_helpers import run_cli

    out = str(tmp_path_factory.mktemp("runs") / "scratch-ceil")
    assert run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--out", out) == 0
    return out
