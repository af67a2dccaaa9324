"""The experiment runner (experiments/run.py), runs that succeed: a ceil run's outputs (every
other algorithm's: test_train.py), exact resume, adaptation from a checkpoint or a policy file,
the start chosen as SPEC 7b says, and what a run says while it works."""
import csv
import json
import os
import subprocess
import sys

import pytest

from ceil_jax import checkpoint as CK
from ceil_jax import progress as PG
from ceil_jax import plotting as PL
from ceil_jax import tables as TB
from ceil_jax import cli as CLI
from ceil_jax import run_folder as RF
from ceil_jax import driver as DR
from cli_helpers import TINY, check_outputs, run_cli, snapshot_files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_scratch_run_writes_every_output(pretrained):
    rows, cfg = check_outputs(pretrained, 96)
    assert cfg["setting"] == "scratch" and cfg["config"]["teacher"] == "top_down"
    # the summary splits this process's wall time into parts that leave little unaccounted
    t = json.load(open(os.path.join(pretrained, "summary.json")))["time_this_process"]
    assert sorted(t) == ["compile_s", "eval_s", "other_s", "outputs_s", "setup_s", "total_s", "train_s"]
    assert all(t[k] > 0 for k in ("compile_s", "eval_s", "outputs_s", "setup_s", "total_s"))
    assert 0 <= t["other_s"] <= 0.05 * t["total_s"] + 0.5, t
    assert os.listdir(os.path.join(pretrained, "checkpoints", "state"))
    assert os.path.exists(os.path.join(pretrained, "checkpoints", "evals", "index.jsonl"))


# smelt_silver is the same code path as bake_beef with another task id (one more compiled program,
# ~1 minute on 2 cores): slow, run with -m slow
@pytest.mark.parametrize("setting, task", [("env_adapt", None), ("task_adapt", "bake_beef"),
                                           pytest.param("task_adapt", "smelt_silver", marks=pytest.mark.slow)])
def test_adaptation_settings_start_from_the_checkpoint(setting, task, pretrained, tmp_path):
    out = str(tmp_path / setting)
    # env_adapt with 2 seeds: the program test_load_init_loads_parameters_known_set_and_rho reuses
    extra = ["--task", task] if task else ["--seeds", "2"]
    # the tiny pre-training is top_down and never succeeds: --init-unchecked, in so many words
    assert run_cli("--setting", setting, *extra, "--init", pretrained, "--init-success", "0.5", "--init-unchecked",
                   "--budget", "64", "--out", out) == 0
    rows, cfg = check_outputs(out, 64)
    assert cfg["config"]["teacher"] == "performance"  # the paper's adaptation teacher
    assert cfg["config"]["layout"] == ("shifted" if setting == "env_adapt" else "train")
    assert cfg["config"]["task"] == (task or "bake_pork")
    assert cfg["config"]["target_every"] == CLI.DEFAULT_TARGET_EVERY[setting] == 50
    # every success is 0: the closest to 0.5 is a tie, broken by the fewest requests
    assert cfg["init_policy"]["requests"] == 0 and cfg["init_policy"]["lane"] == 0
    assert cfg["init_policy"]["algo"] == "ceil" and cfg["init_policy"]["teacher"] == "top_down"
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["requests"] == [64] * len(summary["requests"])  # each lane stops at its budget exactly
    assert summary["start_success"]["per_seed"] == [float(r["eval_success"]) for r in rows if r["requests"] == "0"]
    assert len(summary["start_success"]["per_seed"]) == len(summary["requests"])


def _index(folder, entries):
    evals = os.path.join(folder, "checkpoints", "evals")
    os.makedirs(evals)
    with open(os.path.join(evals, "index.jsonl"), "w") as f:
        for lane, requests, success in entries:
            f.write(json.dumps({"file": f"r{requests}_lane{lane}.npz", "lane": lane, "requests": requests,
                                "eval_success": success}) + "\n")
    return str(folder)


def test_the_start_is_the_snapshot_closest_to_the_target_success(tmp_path):
    from ceil_jax import snapshots as SN
    one = _index(tmp_path / "one", [(0, 0, 0.0), (0, 100, 0.35), (0, 200, 0.62), (0, 300, 0.48), (0, 400, 0.8)])
    # closest to 0.5 is 0.48 (at 300), not the first one above 0.5 (0.62 at 200)
    assert SN.closest(one, 0.5)["requests"] == 300
    assert SN.closest(one, 0.9)["requests"] == 400 and SN.closest(one, 0.6)["requests"] == 200
    tie = _index(tmp_path / "tie", [(0, 0, 0.0), (0, 100, 0.4), (0, 200, 0.6), (0, 300, 0.4)])
    assert SN.closest(tie, 0.5)["requests"] == 100  # equally close: the earlier one
    two = _index(tmp_path / "two", [(0, 0, 0.0), (1, 0, 0.0), (0, 100, 0.3), (1, 100, 0.7), (0, 200, 0.52)])
    with pytest.raises(SN.SnapshotError, match=r"lanes \[0, 1\]: name one with --init-lane"):
        SN.closest(two, 0.5)
    assert SN.closest(two, 0.5, lane=0)["requests"] == 200 and SN.closest(two, 0.5, lane=1)["requests"] == 100
    with pytest.raises(SN.SnapshotError, match="--init-lane 2"):
        SN.closest(two, 0.5, lane=2)


ZEN1 = ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n"
        "stepping\t: 2\nflags\t\t: fpu sse4_2 avx fma avx2 bmi2\n\nprocessor\t: 1\nmodel name\t: Other\n")
ZEN5 = ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n"
        "stepping\t: 1\nflags\t\t: sse4_2 avx avx2 avx512f avx512bw avx512vl\n")
ARM = "processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd sve\nCPU implementer\t: 0x41\n"


def test_the_cpu_is_read_from_cpuinfo_and_a_change_of_cpu_is_noted():
    zen1, zen5, arm = RF.cpu_of(ZEN1), RF.cpu_of(ZEN5), RF.cpu_of(ARM)
    assert zen1 == {"cpu": "AMD EPYC", "cpu_id": "AuthenticAMD 23/1/2", "cpu_vector_isa": "avx2"}
    assert zen5 == {"cpu": "AMD EPYC", "cpu_id": "AuthenticAMD 26/2/1", "cpu_vector_isa": "avx512f"}
    assert arm == RF.cpu_of("") == {"cpu": None, "cpu_id": None, "cpu_vector_isa": None}
    # one model name, two CPUs: told apart by family/model/stepping
    note = RF.cpu_note(zen1, zen5)
    assert note.startswith("note: ") and "\n" not in note
    assert "(AMD EPYC, AuthenticAMD 23/1/2, avx2)" in note and "(AMD EPYC, AuthenticAMD 26/2/1, avx512f)" in note
    assert RF.cpu_note(zen5, zen5) is None and RF.cpu_note({}, zen5) is None and RF.cpu_note(zen1, arm) is None
    # a run whose config.json predates cpu_id: the vector extension decides
    assert RF.cpu_note({"cpu_vector_isa": "avx2"}, zen5) and RF.cpu_note({"cpu_vector_isa": "avx512f"}, zen5) is None


def test_resume_gives_the_same_final_metrics_as_an_uninterrupted_run(tmp_path, monkeypatch, capsys):
    """... and says so in one line where the run was started on a CPU of another vector extension
    (here config.json is edited to say so: the run itself is this machine's)."""
    args = ["--algo", "ceil", "--budget", "160", "--eval-every", "32", "--checkpoint-every", "64"]
    whole, part = str(tmp_path / "whole"), str(tmp_path / "part")
    assert run_cli(*args, "--out", whole) == 0
    real_step, calls = DR.Run.step, {"n": 0}
    ckdir = os.path.join(part, "checkpoints", "state")

    def interrupted(self):
        calls["n"] += 1
        if CK.steps(ckdir):  # after the first checkpoint (64 requests), before the end
            assert int(self.requests().min()) < 160
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(DR.Run, "step", interrupted)
    capsys.readouterr()
    # a KeyboardInterrupt inside a chunk (not a deferred SIGINT): the last checkpoint is where it goes on
    assert run_cli(*args, "--out", part) == 130
    at, = CK.steps(ckdir)  # the first chunk's end at or past 64 requests, within a chunk's 32
    assert 64 <= at < 96 and capsys.readouterr().err == \
        f"interrupted at {at} requests; checkpoint at {at}; continue with --resume\n"
    monkeypatch.setattr(DR.Run, "step", real_step)
    assert not os.path.exists(os.path.join(part, "summary.json"))
    cfg_path = os.path.join(part, "config.json")
    cfg = json.load(open(cfg_path))
    here = cfg["versions"]
    assert here["cpu_vector_isa"] in RF.VECTOR_ISAS or os.uname().machine != "x86_64", here
    cfg["versions"] = here | {"cpu": "Another CPU", "cpu_id": "Vendor 1/2/3", "cpu_vector_isa": "sse4_2"}
    json.dump(cfg, open(cfg_path, "w"))
    capsys.readouterr()
    assert run_cli(*args, "--out", part, "--resume") == 0
    err = capsys.readouterr().err
    if here["cpu_id"] is not None:
        assert "started on another CPU (Another CPU, Vendor 1/2/3, sse4_2) than this one" in err, err
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    a = list(csv.DictReader(open(os.path.join(whole, "metrics.csv"))))
    b = list(csv.DictReader(open(os.path.join(part, "metrics.csv"))))
    assert len(a) >= 5 and strip(a) == strip(b)
    sa, sb = (json.load(open(os.path.join(p, "summary.json"))) for p in (whole, part))
    assert sa["final_success"] == sb["final_success"] and sa["requests"] == sb["requests"]
    assert sa["updates"] == sb["updates"]



def test_run_py_help_and_plot_py(pretrained, tmp_path):
    env = dict(os.environ)
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "run.py"), "--help"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert r.returncode == 0 and "--algo {ceil,ahil,hil,fil,frl}" in r.stdout and "--resume" in r.stdout
    figs = str(tmp_path / "figs")
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "plot.py"), pretrained, "--out", figs],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(figs)) == ["levels_scratch_bake_pork_top_down.png", "success_scratch_bake_pork_top_down.png"]


def test_load_init_loads_parameters_known_set_and_rho(pretrained):
    """The last policy snapshot of the pre-trained run (after its updates, so it differs from a
    fresh network) is what every lane of the new run starts from: parameters, target, the known
    set and the performance teacher's rho."""
    import jax
    import numpy as np

    from ceil_jax import Config
    folder = os.path.join(pretrained, "checkpoints", "evals")
    entries = [json.loads(line) for line in open(os.path.join(folder, "index.jsonl"))]
    last = max(entries, key=lambda e: e["requests"])
    data = dict(np.load(os.path.join(folder, last["file"])))
    # the configuration of the env_adapt CLI run above (2 seeds): its compiled program is reused
    cfg = Config(algo="ceil", teacher="performance", layout="shifted", n_worlds=4, chunk=8, batch_size=16,
                 replay_capacity=4096, eval_layouts=4, seeds=2)
    run = DR.Run(cfg, jax.random.PRNGKey(42))
    fresh = jax.tree.map(np.array, run.learner.params)
    # make the snapshot's known set and rho differ from a fresh learner's for sure
    data["known"] = ~np.asarray(run.learner.proto.known[0])
    data["rho"] = np.linspace(0.1, 0.9, data["rho"].shape[0]).astype(np.float32)
    path = os.path.join(str(os.path.dirname(pretrained)), "edited_snapshot.npz")
    np.savez(path, **data)
    from ceil_jax import snapshots as SN
    run.learner = SN.load(run.learner, path, run.trainer.place)
    flat, _ = jax.tree_util.tree_flatten_with_path(run.learner.params)
    differs = 0
    for (p, leaf), old in zip(flat, jax.tree.leaves(fresh)):
        want = data["params/" + jax.tree_util.keystr(p)]
        for lane in range(2):
            np.testing.assert_array_equal(np.asarray(leaf[lane]), want)
        differs += not np.array_equal(want, old[0])
    assert differs > 0  # the snapshot is not a fresh initialisation
    for a, b in zip(jax.tree.leaves(run.learner.target), jax.tree.leaves(run.learner.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for lane in range(2):
        np.testing.assert_array_equal(np.asarray(run.learner.proto.known[lane]), data["known"])
        np.testing.assert_allclose(np.asarray(run.learner.proto.rho[lane]), data["rho"])
    # --init-reset rho: the same start but rho as a fresh learner's (0), the rest carried over
    fresh_rho = np.asarray(DR.Run(cfg, jax.random.PRNGKey(42)).learner.proto.rho)
    assert not fresh_rho.any()
    again = SN.load(DR.Run(cfg, jax.random.PRNGKey(42)).learner, path, run.trainer.place, reset=("rho",))
    np.testing.assert_array_equal(np.asarray(again.proto.rho), fresh_rho)
    np.testing.assert_array_equal(np.asarray(again.proto.known), np.asarray(run.learner.proto.known))
    for a, b in zip(jax.tree.leaves(again.params), jax.tree.leaves(run.learner.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_fresh_learners_known_set_is_what_a_bake_pork_policy_knows():
    """Why --init-reset cannot name the known set: the shipped policies' known set is every fresh
    learner's (Config.known: the bake_pork tree + get_iron), in every adaptation setting."""
    import numpy as np

    from ceil_jax import Config, tasks as T
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for setting_task in ("bake_pork", "bake_beef", "smelt_silver"):
        want = set(Config(task=setting_task).known_tasks)
        for algo in ("ceil", "ahil", "hil"):
            known = np.load(os.path.join(root, "policies", f"{algo}_performance.npz"))["known"]
            assert {T.NAMES[i] for i in np.flatnonzero(known)} == want



def test_a_policy_file_is_exported_checked_and_adapted_from(pretrained, tmp_path, capsys):
    """export_policy writes one snapshot with its meta and sha256; --init takes the file (its
    algorithm and teacher checked like a run folder's); an edited file is refused."""
    import numpy as np

    from ceil_jax import snapshots as SN
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    import export_policy
    dest = str(tmp_path / "policies" / "ceil.npz")
    assert export_policy.main([pretrained, "--success", "0.5", "--out", dest]) == 0
    meta = json.loads(capsys.readouterr().out)
    assert meta["algo"] == "ceil" and meta["teacher"] == "top_down" and meta["lane"] == 0
    arrays, read_meta = SN.read(dest)
    assert read_meta == {k: v for k, v in meta.items() if k != "file"}
    snap = dict(np.load(os.path.join(pretrained, "checkpoints", "evals", SN.closest(pretrained, 0.5)["file"])))
    assert sorted(arrays) == sorted(snap)
    for k in snap:
        np.testing.assert_array_equal(arrays[k], snap[k])
    # a policy file is refused like a run folder's snapshot: teacher differs, success 0
    out = str(tmp_path / "adapt")
    assert run_cli("--setting", "env_adapt", "--init", dest, "--out", out) == 2
    assert "teacher 'top_down', this run is 'performance'" in capsys.readouterr().err
    assert run_cli("--setting", "env_adapt", "--init", dest, "--init-success", "0.5", "--out", out) == 2
    assert "one policy file" in capsys.readouterr().err
    assert run_cli("--setting", "env_adapt", "--seeds", "2", "--init", dest, "--init-unchecked", "--budget", "64",
                   "--out", out) == 0
    cfg = json.load(open(os.path.join(out, "config.json")))
    assert cfg["init_policy"]["file"] == os.path.abspath(dest) and cfg["init_policy"]["source"] == "scratch-ceil"
    # one changed number and the file no longer matches its sha256
    data = dict(np.load(dest))
    data["rho"] = data["rho"] + np.float32(0.5)
    np.savez(dest, **data)
    with pytest.raises(SN.SnapshotError, match="does not match its sha256"):
        SN.read(dest)


def test_first_seed_trains_that_seed_of_the_key_and_numbers_it(pretrained, tmp_path, capsys):
    """``--first-seed 1`` (1 seed) trains seed 1 of --key's stream, the second lane of a 2-seed
    run: its request-0 snapshot holds the initial parameters drawn from that lane's key;
    metrics.csv calls it seed 1; config.json records it; --resume with another first seed or
    key is refused, naming both."""
    import jax
    import numpy as np

    from ceil_jax import snapshots as SN
    key = jax.random.PRNGKey(0)
    np.testing.assert_array_equal(DR.lane_keys(key, 2, first=1), DR.lane_keys(key, 3)[1:])
    out = str(tmp_path / "seed1")
    args = ["--algo", "ceil", "--budget", "64", "--eval-every", "32", "--first-seed", "1"]
    assert run_cli(*args, "--out", out) == 0
    rows, cfg = check_outputs(out, 64)
    assert {r["seed"] for r in rows} == {"1"} and cfg["first_seed"] == 1
    config = CLI.build(CLI.parser().parse_args([*args, *TINY]))[0]
    expected = DR.Run(config, key, keys=DR.lane_keys(key, 2)[1:]).learner.params
    first, = [e for e in SN.entries(out) if e["requests"] == 0]
    with np.load(os.path.join(out, "checkpoints", "evals", first["file"])) as snap:
        leaves = jax.tree_util.tree_flatten_with_path(expected)[0]
        assert len(leaves) == 28  # the default network's: 4 convolutions, 5 LayerNorms, 5 dense layers (J_com's head one)
        for p, leaf in leaves:
            np.testing.assert_array_equal(snap["params/" + jax.tree_util.keystr(p)], np.asarray(leaf)[0])
    capsys.readouterr()
    for other, said in ((["--first-seed", "0"], "first_seed 1 there, 0 here"), (["--key", "5"], "key 0 there, 5 here")):
        argv = [a for a in args if a not in ("--first-seed", "1")] + (["--first-seed", "1"] if "--key" in other else [])
        assert run_cli(*argv, *other, "--resume", "--out", out) == 2
        assert said in capsys.readouterr().err


def test_extend_continues_a_finished_run_to_a_larger_budget_in_a_new_folder(pretrained, tmp_path, capsys):
    """``--extend`` (the 2M level runs from the 600K ones): the new folder starts from the
    finished run's final checkpoint, state for state; keeps its rows and snapshots; evaluates on
    past the next multiples of --eval-every; ends at the new budget exactly; the source is
    untouched."""
    import jax
    import numpy as np

    from ceil_jax import snapshots as SN
    before = snapshot_files(pretrained)
    out = str(tmp_path / "extended")
    args = ["--algo", "ceil", "--eval-every", "48", "--budget", "160"]
    assert run_cli(*args, "--extend", pretrained, "--out", out) == 0
    assert snapshot_files(pretrained) == before
    rows, cfg = check_outputs(out, 160)
    assert cfg["extended_from"] == {"folder": pretrained, "budget": 96} and cfg["extend"] == pretrained
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    old = list(csv.DictReader(open(os.path.join(pretrained, "metrics.csv"))))
    assert strip(rows[:len(old)]) == strip(old)  # the source's rows, as they were
    # evaluations fall at the first chunk boundary at or past each multiple of 48 (a chunk is up to
    # 4 worlds x 8 micro-steps = 32 requests), the last at the new budget exactly
    at = [int(r["requests"]) for r in rows]
    assert at[:len(old)] == [int(r["requests"]) for r in old] and at[0] == 0 and at[len(old) - 1] == 96
    assert at[-1] == 160 and len(at) in (len(old) + 1, len(old) + 2)  # (the one due at 144: at 144-159, or at the end)
    for k, r in enumerate(at[1:-1], start=1):
        assert k * 48 <= r < k * 48 + 32, at
    assert int(rows[-1]["micro_steps"]) > int(rows[len(old) - 1]["micro_steps"]) > 0  # (no updates: the tiny replay never fills)
    assert SN.entries(out)[:len(old)] == SN.entries(pretrained)  # its snapshots carried over, then the new ones
    assert [e["requests"] for e in SN.entries(out)] == at
    # the extension's first checkpoint (at 96) is the source's last one, every array of the state
    ckdir = os.path.join(out, "checkpoints", "state")
    assert CK.steps(ckdir)[0] == 96
    config = CLI.build(CLI.parser().parse_args([*args, *TINY]))[0]
    key = jax.random.PRNGKey(0)
    src = CK.restore(os.path.join(pretrained, "checkpoints", "state"), DR.Run(config, key), other_budget=True)
    ext = CK.restore(ckdir, DR.Run(config, key), step=96)
    a, b = jax.tree.leaves(src.learner), jax.tree.leaves(ext.learner)
    assert len(a) == len(b) > 30
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert src.rows == ext.rows and src.counters["done"] == [True]
    # resumed with its arguments it is complete; without --extend they differ
    capsys.readouterr()
    assert run_cli(*args, "--extend", pretrained, "--resume", "--out", out) == 2
    assert "is complete" in capsys.readouterr().err
    assert run_cli(*args, "--resume", "--out", out) == 2
    assert "extend" in capsys.readouterr().err


SHIPPED = os.path.join(ROOT, "policies")


def test_a_shipped_policy_adapts_on_a_fresh_clone(tmp_path):
    """Each committed policy file (policies/, SHA256SUMS) holds its checksum, comes from a
    bake_pork run with the performance teacher that solved unseen layouts, and starts a
    task_adapt smelt_silver run of its algorithm with a tiny budget: the run's request-0
    snapshot is the file's parameters, known set and rho, bit for bit."""
    import hashlib

    import numpy as np

    from ceil_jax import snapshots as SN
    files = sorted(f for f in os.listdir(SHIPPED) if f.endswith(".npz"))
    assert "hil_performance.npz" in files, files
    sums = dict(line.split()[::-1] for line in open(os.path.join(SHIPPED, "SHA256SUMS")))
    assert sorted(sums) == files
    for f in files:
        assert hashlib.sha256(open(os.path.join(SHIPPED, f), "rb").read()).hexdigest() == sums[f], f
    readme = open(os.path.join(SHIPPED, "README.md")).read().splitlines()
    for f in files:  # every file: its name says its algorithm, it solved unseen layouts, its README row says where from
        _, meta = SN.read(os.path.join(SHIPPED, f))
        assert (meta["algo"] + "_performance.npz", meta["teacher"], meta["task"]) == (f, "performance", "bake_pork")
        # the common success 0.5: within ship_policies' default gap 0.1, ahil's within the 0.2 it was shipped with
        assert abs(meta["eval_success"] - 0.5) <= (0.2 if meta["algo"] == "ahil" else 0.1), (f, meta["eval_success"])
        row, = [line for line in readme if line.startswith(f"| `{f}` |")]
        assert f"`research/runs/{meta['source']}`" in row and f"| {meta['lane']} | {meta['requests']:,} | {meta['eval_success']:.2f} |" in row, row
    path = os.path.join(SHIPPED, "hil_performance.npz")
    arrays, meta = SN.read(path)
    out = str(tmp_path / "adapt")
    assert run_cli("--algo", "hil", "--setting", "task_adapt", "--task", "smelt_silver", "--init", path,
                   "--budget", "32", "--eval-every", "32", "--out", out) == 0
    rows, cfg = check_outputs(out, 32)
    assert cfg["init_policy"]["file"] == path and cfg["init_policy"]["eval_success"] == meta["eval_success"]
    # the policy predates the default's shape and activation: the run took the policy's network
    from ceil_jax.network import PAPER_ENCODER
    assert (cfg["config"]["encoder"], cfg["config"]["activation"]) == (list(PAPER_ENCODER), "relu")
    from ceil_jax import Config
    assert Config(algo="hil").encoder != PAPER_ENCODER
    first, = [e for e in SN.entries(out) if e["requests"] == 0]
    with np.load(os.path.join(out, "checkpoints", "evals", first["file"])) as snap:
        assert sorted(snap) == sorted(arrays)
        for k in arrays:
            np.testing.assert_array_equal(snap[k], arrays[k], err_msg=k)
    # a network field given on the command line stays, and is refused where the policy does not fit it
    assert run_cli("--algo", "hil", "--setting", "task_adapt", "--task", "smelt_silver", "--init", path,
                   "--budget", "32", "--set", "encoder=(16,32,64,64)", "--out", str(tmp_path / "nofit")) == 2


def test_a_run_written_before_a_field_existed_resumes_with_the_value_it_ran_with():
    """config.json of runs from before SPEC 7b has no rho_rule or level_rule: they ran with the
    rules now called 'pops' and 'depth', so only those arguments resume them."""
    from ceil_jax import Config
    old = CK.config_dict(Config(algo="hil", rho_rule="pops", level_rule="depth"))
    del old["rho_rule"], old["level_rule"]
    old = json.loads(json.dumps(old))
    assert CK.config_differences(old, Config(algo="hil", rho_rule="pops", level_rule="depth")) == {}
    assert CK.config_differences(old, Config(algo="hil")) == {"level_rule": ("depth", "tree"),
                                                              "rho_rule": ("pops", "executions")}
    diff = CK.config_differences(old, Config(algo="ceil", rho_rule="pops", level_rule="depth"))
    assert diff["algo"] == ("hil", "ceil") and "rho_rule" not in diff and "level_rule" not in diff
    # runs from before issue 21's fast kernels (no 'kernels' field) computed with flax's layers
    older = dict(old)
    del older["kernels"]
    assert CK.config_differences(older, Config(algo="hil", rho_rule="pops", level_rule="depth")) == \
        {"kernels": ("flax", "fast")}
    assert CK.config_differences(older, Config(algo="hil", rho_rule="pops", level_rule="depth", kernels="flax")) == {}
    # runs from before exec_noops imitated every decision of their executions (SPEC 6)
    ceil = json.loads(json.dumps(CK.config_dict(Config(algo="ceil"))))
    del ceil["exec_noops"]
    assert CK.config_differences(ceil, Config(algo="ceil")) == {}
    assert CK.config_differences(ceil, Config(algo="ceil", exec_noops="drop")) == {"exec_noops": ("imitate", "drop")}


def test_a_run_says_what_it_is_doing_from_its_first_second(tmp_path, capsys):
    """Without --quiet: a line per stage before the first progress line (the same program as
    the pre-trained run, so nothing compiles here but the stages are still announced)."""
    assert run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--out", str(tmp_path / "loud"),
                   quiet=False) == 0
    err = capsys.readouterr().err
    stages = ["building the protocol", "evaluating on 4 unseen layouts", "compiling the acting chunk",
              "writing the last checkpoint"]
    at = [err.find(s) for s in stages]
    assert all(i >= 0 for i in at) and at == sorted(at), err
    assert err.find("requests ") > at[2]  # the progress line comes after the stages


def test_a_sweep_trains_one_lane_per_value_from_common_keys_and_resumes_only_itself(pretrained, tmp_path, capsys):
    """--sweep cost_wrong=0.05,0.5: two lanes of one program (seed 0 of each value, from the same
    key: equal at request 0), a 'sweep' column, per-value summary and figures; --resume with
    another sweep, or a run resumed with another value, is refused in one line."""
    out = str(tmp_path / "sweep")
    args = ["--algo", "ceil", "--budget", "96", "--eval-every", "48", "--sweep", "cost_wrong=0.05,0.5"]
    assert run_cli(*args, "--out", out) == 0
    with open(os.path.join(out, "metrics.csv")) as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames[:2] == ["seed", "sweep"]
        rows = list(reader)
    assert {(r["seed"], r["sweep"]) for r in rows} == {("0", "cost_wrong=0.05"), ("0", "cost_wrong=0.5")}
    start = [r for r in rows if float(r["requests"]) == 0]
    assert len(start) == 2 and all(start[0][k] == start[1][k] for k in ("eval_success", "heldout_nav_accuracy",
                                                                        "heldout_other_accuracy"))
    cfg = json.load(open(os.path.join(out, "config.json")))
    assert cfg["sweep"] == {"name": "cost_wrong", "values": [0.05, 0.5]}  # as written (each the float32 below)
    meta = CK.read_meta(os.path.join(out, "checkpoints", "state"))
    assert meta["values"]["cost_wrong"] == [0.05000000074505806, 0.5]
    summ = json.load(open(os.path.join(out, "summary.json")))
    assert sorted(summ["sweep"]["per_value"]) == ["cost_wrong=0.05", "cost_wrong=0.5"]
    assert len(summ["final_success"]["per_seed"]) == 2
    runs = PL.variants(PL.load(out))
    # labels: what differs from the CLI's defaults (the tiny sizes), and the swept value where it does
    plain, swept = (r.label for r in runs)
    assert "cost_wrong" not in plain and swept == plain[:-1] + ", cost_wrong=0.5)", (plain, swept)
    assert all(len(r.rows) == 3 for r in runs)
    assert f"| `{os.path.basename(out)}`: {swept} | scratch bake_pork top_down | 0 |" in TB.markdown([PL.load(out)])
    # resume: another sweep, or another value than the run's, is refused before anything is built
    capsys.readouterr()
    other = ["--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume"]
    assert run_cli(*other, "--sweep", "cost_wrong=0.05,0.4", "--out", out) == 2
    assert "sweep" in capsys.readouterr().err
    assert run_cli(*other, "--cost-wrong", "0.1", "--out", pretrained) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cost_wrong 0.05" in err[0], err


def test_ctrl_c_in_the_chunk_that_wrote_a_checkpoint_keeps_that_checkpoint(tmp_path, monkeypatch, capsys):
    """A deferred Ctrl-C that lands in the chunk whose end writes a periodic checkpoint: that
    checkpoint is the interrupt's (orbax refused a second save of the same step: exit 1 and a
    traceback, session 33's queue), the line and exit 130 as always."""
    args = ["--algo", "ceil", "--budget", "160", "--eval-every", "32", "--checkpoint-every", "64"]
    part = str(tmp_path / "part")
    ckdir = os.path.join(part, "checkpoints", "state")

    class AskedOnceCheckpointed(PG.Interrupt):  # Ctrl-C "pressed" during the chunk that reached 64 requests
        asked = property(lambda self: bool(CK.steps(ckdir)), lambda self, value: None)

    monkeypatch.setattr(PG, "Interrupt", AskedOnceCheckpointed)
    capsys.readouterr()
    assert run_cli(*args, "--out", part) == 130
    at, = CK.steps(ckdir)  # the chunk that reached 64 requests (at most 32 past it) wrote it, once
    assert 64 <= at < 96 and capsys.readouterr().err == \
        f"interrupted at {at} requests; checkpoint at {at}; continue with --resume\n"


def test_ctrl_c_checkpoints_the_last_chunk_and_resume_ends_as_an_uninterrupted_run(tmp_path):
    """SIGINT to experiments/run.py mid-way printed a 77-line traceback and lost everything
    since the last checkpoint: now the chunk in flight ends, a checkpoint of that state is
    written, one line says where and what continues it, the exit status is 130, and --resume
    ends where the uninterrupted run does (no periodic checkpoint here: only the interrupt's)."""
    import re
    import signal
    import time
    budget = 2048
    args = ["--algo", "ceil", "--budget", str(budget), "--eval-every", "256", "--checkpoint-every", str(10 * budget),
            "--replay-ratio", "1"]
    whole, part = str(tmp_path / "whole"), str(tmp_path / "part")
    assert run_cli(*args, "--out", whole) == 0  # (first: the T* table is then on disk for the subprocess)
    # (Python's SIGINT handler installed in the child before run.py starts: a suite started in the
    # background, as a CI job may be, passes SIGINT on ignored, and Python then installs none)
    script = os.path.join(ROOT, "experiments", "run.py")
    boot = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", boot, script, *args, *TINY, "--out", part],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    index = os.path.join(part, "checkpoints", "evals", "index.jsonl")
    deadline = time.monotonic() + 600
    while not (os.path.exists(index) and any(json.loads(line)["requests"] >= 256 for line in open(index))):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # mid-way: an evaluation past 0 is written, the budget far off
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    m = re.fullmatch(r"interrupted at ([\d,]+) requests; checkpoint at \1; continue with --resume\n", err)
    assert m, err  # one line, no traceback, no library warnings
    at = int(m[1].replace(",", ""))
    assert 256 <= at < budget
    ckdir = os.path.join(part, "checkpoints", "state")
    assert CK.steps(ckdir) == [at]  # the state of the last chunk run: nothing of it lost
    assert CK.read_meta(ckdir)["rows"][-1]["requests"] <= at and not os.path.exists(os.path.join(part, "summary.json"))
    assert run_cli(*args, "--out", part, "--resume") == 0
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    a = list(csv.DictReader(open(os.path.join(whole, "metrics.csv"))))
    b = list(csv.DictReader(open(os.path.join(part, "metrics.csv"))))
    assert len(a) == 9 and strip(a) == strip(b)
    sa, sb = (json.load(open(os.path.join(p, "summary.json"))) for p in (whole, part))
    for k in ("final_success", "best_success", "requests", "updates", "updates_per_seed"):
        assert sa[k] == sb[k], k
    assert sa["updates"] > 0


def test_extend_and_resume_say_what_they_do(pretrained, tmp_path, capsys):
    """--extend ran ~40 s without a stage line: it says when it restores the source's final
    checkpoint and carries its outputs over, before the first chunk compiles."""
    out = str(tmp_path / "extended")
    assert run_cli("--algo", "ceil", "--eval-every", "48", "--budget", "128", "--extend", pretrained, "--out", out,
                   quiet=False) == 0
    err = capsys.readouterr().err
    stages = [f"--extend: restoring the final checkpoint of {pretrained} (96 requests per seed)",
              "--extend: carrying its metrics and policy snapshots over", "compiling the acting chunk"]
    at = [err.find(s) for s in stages]
    assert all(i >= 0 for i in at) and at == sorted(at), err


def test_evaluations_land_on_the_chunk_grain_and_the_docs_say_so(pretrained):
    """Evaluations asked every 10,000 requests landed at 10,240: each falls at the end of the
    first chunk reaching its multiple of --eval-every, at most --worlds x --chunk requests past
    it; --help and docs/usage.md say so where they describe --eval-every."""
    rows = list(csv.DictReader(open(os.path.join(pretrained, "metrics.csv"))))
    grain = 4 * 8  # TINY: --worlds 4, --chunk 8 (a chunk makes at most one request per world and micro-step)
    at = [int(r["requests"]) for r in rows]
    assert at[0] == 0 and at[-1] == 96
    for k, r in enumerate(at[1:-1], start=1):
        assert k * 48 <= r < k * 48 + grain, at
    helped = " ".join(CLI.parser().format_help().split())
    assert "each falls at the end of the first chunk that reaches its multiple, up to --worlds x --chunk requests " \
           "past it" in helped
    row, = [line for line in open(os.path.join(ROOT, "docs", "usage.md")) if line.startswith("| `--eval-every`")]
    assert "chunk" in row and "10,240" in row, row


def test_a_finished_run_stopped_before_its_outputs_resumes_to_write_them(pretrained, tmp_path):
    """A run whose last checkpoint is at its budget but whose summary.json was never written
    (stopped while writing its outputs) resumes to write them: the checkpoint of that step is
    kept, not saved again (orbax refused a second save of one step: a traceback, exit 1)."""
    import shutil
    out = str(tmp_path / "unfinished")
    shutil.copytree(pretrained, out)
    os.remove(os.path.join(out, "summary.json"))
    ckdir = os.path.join(out, "checkpoints", "state")
    before = CK.steps(ckdir)
    assert run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume", "--out", out) == 0
    assert CK.steps(ckdir) == before and os.path.exists(os.path.join(out, "summary.json"))
    timeless = lambda path: {k: v for k, v in json.load(open(path)).items() if not k.startswith("time")}  # noqa: E731
    assert timeless(os.path.join(out, "summary.json")) == timeless(os.path.join(pretrained, "summary.json"))
