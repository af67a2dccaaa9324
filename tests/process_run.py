"""Run by tests/test_devices.py as two processes of one run (``jax.distributed`` on localhost,
gloo collectives, one CPU device each): ``process_run.py MODE OUT.npz CKPT_DIR PROCESS_ID PORT``.

MODE ``units``: ceil_jax.devices over the two processes, checked here by hand (the mesh and its
refusals, ``place``, ``host``, ``lane_local``, ``share``); prints ``units ok``.

MODE ``train``: both processes train device_run.py's tiny 2-lane ceil run (same key) for CHUNKS - 1 chunks,
checkpoint it into CKPT_DIR (orbax, every process its own lane's shards), restore it into a fresh
run and train one more chunk.  Process 0 writes the parameters and counters (gathered) to
OUT.npz as device_run.py does.  (Evaluation over processes: test_devices.py's slow command-line
test, whose metric rows must equal one process's.)

MODE ``interrupt``: ``process_run.py interrupt AT - PROCESS_ID PORT ARGS...`` runs experiments/run.py's
main on ARGS in both processes and stops it (KeyboardInterrupt, exit 3, printing ``interrupted at
R``) at the first chunk where every lane has AT requests or more: the same chunk in both
processes, since their host counters are the same.  The slow command-line test resumes it."""
import os
import sys

os.environ.update({"CEIL_JAX_COORDINATOR": f"localhost:{sys.argv[5]}", "CEIL_JAX_NUM_PROCESSES": "2",
                   "CEIL_JAX_PROCESS_ID": sys.argv[4]})

import jax  # noqa: E402
import numpy as np  # noqa: E402

from ceil_jax import Config  # noqa: E402  (starts jax.distributed)
from ceil_jax import checkpoint as CK  # noqa: E402
from ceil_jax import devices as DV  # noqa: E402
from ceil_jax import driver as DR  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from device_run import CHUNKS, TINY, chunks  # noqa: E402


def units():
    me = jax.process_index()
    layout = DV.Layout(2, 16)
    assert (layout.lane_groups, layout.batch_splits, layout.devices) == (2, 1, 2), layout
    assert [layout.lane_process(lane) for lane in (0, 1)] == [0, 1]
    assert (DV.Layout(1, 16).lane_groups, DV.Layout(1, 16).batch_splits) == (1, 2)  # 1 lane: its batch split
    for args, match in (((2, 16, 1), "devices=1: with 2 processes .* allowed: None \\(all\\) or 2"),
                        ((1, 15), "1 lane\\(s\\) with batch 15 use 1 of the 2 devices of 2 processes")):
        try:
            DV.Layout(*args)
        except ValueError as e:
            import re
            assert re.search(match, str(e)), str(e)
        else:
            raise AssertionError(f"Layout{args} was not refused")
    tree = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array([[1, 2], [3, 4]], np.int32)}
    placed = layout.place(tree)
    assert not placed["a"].is_fully_addressable and placed["a"].sharding.is_equivalent_to(layout.lane_sharding, 2)
    assert [s.data.shape for s in placed["a"].addressable_shards] == [(1, 3)]
    for k in tree:
        np.testing.assert_array_equal(DV.host(placed[k]), tree[k])
        np.testing.assert_array_equal(DV.host(jax.jit(lambda x: x * 2)(placed[k])), tree[k] * 2)
    assert layout.lane_local(placed, 1 - me) is None
    mine = layout.lane_local(placed, me)
    assert mine["a"].devices() == {jax.local_devices()[0]}
    np.testing.assert_array_equal(np.asarray(mine["a"]), tree["a"][me])
    np.testing.assert_array_equal(np.asarray(mine["b"]), tree["b"][me])
    rows = np.full((3, 2), np.nan)  # rows 0 and 2 are process 0's, row 1 process 1's
    for i, owner in enumerate((0, 1, 0)):
        if owner == me:
            rows[i] = (10 * i + me + 0.1, -1.5 if i == 1 else np.nan)  # x.1: not a float32
    got = DV.share(rows, [0, 1, 0])
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [[0.1, np.nan], [11.1, -1.5], [20.1, np.nan]])
    DV.barrier("process_run: units")
    print("units ok", flush=True)


def main(out, ckpt):
    assert jax.process_count() == 2 and len(jax.devices()) == 2 and len(jax.local_devices()) == 1, jax.devices()
    cfg = Config(**TINY, seeds=2)
    CK.save(ckpt, chunks(DR.Run(cfg, jax.random.PRNGKey(7)), CHUNKS - 1))
    run = chunks(CK.restore(ckpt, DR.Run(cfg, jax.random.PRNGKey(7))), 1)
    layout = run.trainer.layout
    assert (layout.lane_groups, layout.batch_splits, layout.lane_process(0), layout.lane_process(1)) == (2, 1, 0, 1)
    flat = {"params/" + jax.tree_util.keystr(p): DV.host(x)
            for p, x in jax.tree_util.tree_flatten_with_path(run.learner.params)[0]}
    state = flat | {"requests": DV.host(run.learner.proto.requests), "episodes": run.counters["tot_stats"][:, 0],
                    "replay_size": DV.host(run.learner.replay.size), "updates": DV.host(run.learner.updates)}
    if jax.process_index() == 0:
        np.savez(out, **state)
    DV.barrier("process_run: written")


def interrupted(at, argv):
    from ceil_jax import experiment as EX
    real = DR.Run.step

    def step(self):
        if int(self.requests().min()) >= at:
            raise KeyboardInterrupt
        return real(self)

    DR.Run.step = step
    try:
        EX.main(argv)
    except KeyboardInterrupt:
        print(f"interrupted at {at}", flush=True)
        sys.exit(3)
    raise AssertionError(f"the run ended before {at} requests per lane")


if __name__ == "__main__":
    if sys.argv[1] == "units":
        units()
    elif sys.argv[1] == "interrupt":
        interrupted(int(sys.argv[2]), sys.argv[6:])
    else:
        main(sys.argv[2], sys.argv[3])
