"""Run by tests/test_devices.py in a subprocess started with CEIL_JAX_HOST_DEVICES=4:
``device_run.py OUT.npz SPEC ...`` trains the same tiny ceil run (same key) once per SPEC
``LxD`` (L lanes over D devices; ``LxD-flax`` with Config.kernels='flax') and, for
``resume-LxD``, checkpoints that run one chunk early and restores and finishes it; writes every run's parameters and counters to OUT.npz under
``SPEC/``."""
import sys
import tempfile

import jax
import numpy as np

from ceil_jax import Config
from ceil_jax import checkpoint as CK
from ceil_jax import driver as DR

TINY = dict(n_worlds=4, chunk=8, batch_size=16, replay_capacity=4096, budget=10_000, eval_every=10_000,
            eval_layouts=4, replay_ratio=1.0, learning_starts=16, update_unit="micro_step")
CHUNKS = 4


def state(run):
    flat = {"params/" + jax.tree_util.keystr(p): np.asarray(x)
            for p, x in jax.tree_util.tree_flatten_with_path(run.learner.params)[0]}
    return flat | {"requests": np.asarray(run.learner.proto.requests), "episodes": run.counters["tot_stats"][:, 0],
                   "replay_size": np.asarray(run.learner.replay.size), "updates": np.asarray(run.learner.updates)}


def chunks(run, n):
    """``n`` chunks of acting and updates (Run.step without its evaluations, which test_train.py
    covers: here they would only add compile time)."""
    for _ in range(n):
        stats = run._act()
        if run.learning_started():
            run._learn(run.updates_due(stats))
    return run


def main(out, specs):
    assert len(jax.devices()) == 4, jax.devices()
    arrays = {}
    for spec in specs:
        resume = spec.startswith("resume-")
        shape, _, kernels = spec.removeprefix("resume-").partition("-")
        lanes, devices = (int(x) for x in shape.split("x"))
        cfg = Config(**TINY, seeds=lanes, devices=devices, kernels=kernels or "fast")
        if not resume:
            run = chunks(DR.Run(cfg, jax.random.PRNGKey(7)), CHUNKS)
        else:
            with tempfile.TemporaryDirectory() as d:
                CK.save(d, chunks(DR.Run(cfg, jax.random.PRNGKey(7)), CHUNKS - 1))
                run = chunks(CK.restore(d, DR.Run(cfg, jax.random.PRNGKey(7))), 1)
        layout = run.trainer.layout
        groups, splits = (lanes, devices // lanes) if devices >= lanes else (devices, 1)
        assert (layout.lane_groups, layout.batch_splits) == (groups, splits), layout
        arrays |= {f"{spec}/{k}": v for k, v in state(run).items()}
    np.savez(out, **arrays)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
