"""The experiment runner (experiments/run.py): a ceil run's outputs (every other algorithm's
outputs: test_train.py), exact resume, adaptation from a checkpoint, and bad input refused
without touching anything."""
import contextlib
import csv
import io
import itertools
import json
import os
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from ceil_jax import checkpoint as CK
from ceil_jax import experiment as EX
from ceil_jax import training as TR
from cli_helpers import check_outputs, run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "scratch-ceil")
    assert run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--out", out) == 0
    return out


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
    assert cfg["config"]["target_every"] == EX.DEFAULT_TARGET_EVERY[setting] == 50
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


def test_resume_gives_the_same_final_metrics_as_an_uninterrupted_run(tmp_path, monkeypatch):
    args = ["--algo", "ceil", "--budget", "160", "--eval-every", "32", "--checkpoint-every", "64"]
    whole, part = str(tmp_path / "whole"), str(tmp_path / "part")
    assert run_cli(*args, "--out", whole) == 0
    real_step, calls = TR.Run.step, {"n": 0}
    ckdir = os.path.join(part, "checkpoints", "state")

    def interrupted(self):
        calls["n"] += 1
        if CK.steps(ckdir):  # after the first checkpoint (64 requests), before the end
            assert int(self.requests().min()) < 160
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(TR.Run, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_cli(*args, "--out", part)
    monkeypatch.setattr(TR.Run, "step", real_step)
    assert not os.path.exists(os.path.join(part, "summary.json"))
    assert run_cli(*args, "--out", part, "--resume") == 0
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    a = list(csv.DictReader(open(os.path.join(whole, "metrics.csv"))))
    b = list(csv.DictReader(open(os.path.join(part, "metrics.csv"))))
    assert len(a) >= 5 and strip(a) == strip(b)
    sa, sb = (json.load(open(os.path.join(p, "summary.json"))) for p in (whole, part))
    assert sa["final_success"] == sb["final_success"] and sa["requests"] == sb["requests"]
    assert sa["updates"] == sb["updates"]


def _snapshot(folder):
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            out[p] = open(p, "rb").read()
    return out


def test_bad_input_is_refused_and_destroys_nothing(pretrained, tmp_path, capsys):
    before = _snapshot(pretrained)
    # an existing run without --resume
    assert run_cli("--algo", "ceil", "--budget", "96", "--out", pretrained) == 2
    assert "already holds a run" in capsys.readouterr().err
    # --budget 0
    assert run_cli("--budget", "0", "--out", str(tmp_path / "b0")) == 2
    assert "budget must be a positive integer" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "b0")
    # --resume without a run, and with a different configuration
    assert run_cli("--resume", "--out", str(tmp_path / "none")) == 2
    assert "holds no run" in capsys.readouterr().err
    assert run_cli("--algo", "hil", "--budget", "96", "--eval-every", "48", "--resume", "--out", pretrained) == 2
    assert "arguments differ" in capsys.readouterr().err
    # adaptation without --init, task_adapt without --task
    assert run_cli("--setting", "env_adapt", "--out", str(tmp_path / "e")) == 2
    assert "needs --init" in capsys.readouterr().err
    assert run_cli("--setting", "task_adapt", "--init", pretrained, "--out", str(tmp_path / "t")) == 2
    assert "needs --task" in capsys.readouterr().err
    assert run_cli("--setting", "env_adapt", "--init", str(tmp_path / "nothing"), "--init-success", "0.5",
                   "--out", str(tmp_path / "e2")) == 2
    assert "no evaluated policies" in capsys.readouterr().err
    # SPEC 7b: a run folder needs a target success; a start of another algorithm or teacher, or
    # one that never succeeded, is refused unless --init-unchecked says so
    for extra, words in [((), "choose its snapshot with --init-success"),
                         (("--init-success", "0"), "must lie in (0, 1]"),
                         (("--init-success", "0.5", "--teacher", "top_down", "--algo", "hil"),
                          "the --init policy is algo 'ceil', this run is 'hil'"),
                         (("--init-success", "0.5"), "the --init policy is teacher 'top_down', this run is 'performance'"),
                         (("--init-success", "0.5", "--teacher", "top_down"), "unseen success 0.0: an untrained start")]:
        assert run_cli("--setting", "env_adapt", "--init", pretrained, *extra, "--out", str(tmp_path / "e3")) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err
        assert not os.path.exists(tmp_path / "e3")
    assert run_cli("--init-lane", "0", "--out", str(tmp_path / "e4")) == 2
    assert "pass --init" in capsys.readouterr().err
    # --task: any task with subtasks from scratch, the two adaptation tasks for task_adapt, none for env_adapt
    assert EX.build(EX.parser().parse_args(["--task", "make_stick"]))[0].task == "make_stick"
    assert run_cli("--setting", "task_adapt", "--task", "make_stick", "--init", pretrained, "--out", str(tmp_path / "t2")) == 2
    assert "must be one of bake_beef, smelt_silver" in capsys.readouterr().err
    assert run_cli("--setting", "env_adapt", "--task", "bake_beef", "--init", pretrained, "--out", str(tmp_path / "t3")) == 2
    assert "not for --setting env_adapt" in capsys.readouterr().err
    # unknown choices: argparse exits 2 naming the choices
    with pytest.raises(SystemExit) as e:
        run_cli("--algo", "dqn")
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err
    assert _snapshot(pretrained) == before


def _state_files(folder):
    """The files of the Learner item of every checkpoint of a run folder (<step>/state/..., not the
    JSON meta item), largest first."""
    ckdir = os.path.join(folder, "checkpoints", "state")
    found = [os.path.join(root, f) for root, _, files in os.walk(ckdir) for f in files]
    found = [p for p in found if os.path.relpath(p, ckdir).split(os.sep)[1:2] == ["state"]]
    return sorted(found, key=os.path.getsize, reverse=True)


def _write_garbage(paths):
    for p in paths:
        with open(p, "wb") as fh:
            fh.write(b"garbage")


def _halve(paths):
    for p in paths:
        data = open(p, "rb").read()
        with open(p, "wb") as fh:
            fh.write(data[: len(data) // 2])


def _flip_bytes(paths):
    data = bytearray(open(paths[0], "rb").read())
    for i in range(len(data) // 3, len(data) // 3 + 64):
        data[i] ^= 0xFF
    with open(paths[0], "wb") as fh:
        fh.write(bytes(data))


_DAMAGE = {
    "garbage": lambda files: _write_garbage(files),  # every data file overwritten
    "truncated": lambda files: _halve(files),  # every data file cut to half its length
    # cut or edited in one array's data only: before the issue #11 fix, refused with a multi-line
    # TensorStore dump, or restored silently (orbax keeps no checksum)
    "largest_truncated": lambda files: _halve(files[:1]),
    "edited": _flip_bytes,
}


def _resume_error(copy, capsys):
    """--resume of the run folder ``copy``: its one-line error (asserting exit 2, one line, and
    the folder untouched)."""
    before = _snapshot(copy)
    capsys.readouterr()
    rc = run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume", "--out", copy)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: --resume: checkpoint"), err
    assert _snapshot(copy) == before
    return err[0]


@pytest.mark.parametrize("damage", list(_DAMAGE.values()), ids=list(_DAMAGE))
def test_resume_with_a_damaged_checkpoint_fails_cleanly(damage, pretrained, tmp_path, capsys):
    """Every damage is caught by the file digests saved beside each step, before orbax reads."""
    import shutil
    copy = str(tmp_path / "copy")
    shutil.copytree(pretrained, copy)
    files = _state_files(copy)
    assert len(files) > 3
    damage(files)
    assert "does not match the file digests" in _resume_error(copy, capsys)


def test_resume_checks_the_array_digest_and_orbax_errors_without_file_digests(pretrained, tmp_path, capsys):
    """The two later guards, on their own: a meta item whose array digest was edited (state files
    intact) is refused by the digest of the restored arrays, and a step without its file digests
    (an older checkpoint) whose files are garbage is refused by orbax's own error."""
    import glob
    import shutil
    copy = str(tmp_path / "digest")
    shutil.copytree(pretrained, copy)
    metas = glob.glob(os.path.join(copy, "checkpoints", "state", "*", "meta", "metadata"))
    assert metas
    for path in metas:
        with open(path) as fh:
            meta = json.load(fh)
        meta["digest"] = "0" * 64
        with open(path, "w") as fh:
            json.dump(meta, fh)
    assert "does not match the digest saved with it" in _resume_error(copy, capsys)
    copy = str(tmp_path / "old")
    shutil.copytree(pretrained, copy)
    sidecars = glob.glob(os.path.join(copy, "checkpoints", "state", "*", "files.sha256.json"))
    assert sidecars
    for path in sidecars:
        os.remove(path)
    _write_garbage(_state_files(copy))
    assert "cannot be restored into this run" in _resume_error(copy, capsys)


def test_resume_of_a_complete_run_is_refused(pretrained, tmp_path, capsys):
    import shutil
    copy = str(tmp_path / "copy")
    shutil.copytree(pretrained, copy)
    before = _snapshot(copy)
    rc = run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume", "--out", copy)
    assert rc == 2 and "complete" in capsys.readouterr().err
    assert _snapshot(copy) == before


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
    run = TR.Run(cfg, jax.random.PRNGKey(42))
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


def test_spec_6b_flags_reach_the_config_and_unset_ones_take_the_preset():
    args = EX.parser().parse_args(["--algo", "ahil", "--intention-input", "late", "--norm", "none", "--beta", "0.5",
                                   "--beta-end", "0", "--beta-decay", "0.5", "--td-corrected", "yes",
                                   "--grad-clip", "3", "--batch-shares", "0.6,0.2,0.2", "--update-unit",
                                   "micro_step", "--margin-over", "all", "--exec-cap-scale", "2.5"])
    cfg = EX.build(args)[0]
    assert cfg.exec_cap_scale == 2.5 and EX.build(EX.parser().parse_args([]))[0].exec_cap_scale is None
    assert (cfg.intention_input, cfg.norm, cfg.beta, cfg.beta_end, cfg.beta_decay, cfg.td_corrected) == \
        ("late", "none", 0.5, 0.0, 0.5, True)
    assert (cfg.grad_clip, cfg.batch_shares, cfg.update_unit, cfg.margin_over) == \
        (3.0, (0.6, 0.2, 0.2), "micro_step", "all")
    plain = EX.build(EX.parser().parse_args(["--algo", "ahil"]))[0]
    preset = EX.Config.preset_fields("default", "ahil")
    assert preset["batch_size"] == 192 and preset["margin_over"] == "wrong"  # the per-algorithm part
    assert all(getattr(plain, k) == v for k, v in preset.items())
    paper = EX.build(EX.parser().parse_args(["--algo", "ahil", "--preset", "paper"]))[0]
    assert all(getattr(paper, k) == v for k, v in EX.PRESET_FIELDS["paper"].items())
    hil = EX.build(EX.parser().parse_args(["--algo", "hil"]))[0]
    assert (hil.batch_size, hil.batch_shares, hil.margin_over) == (128, "uniform", "all")


# --- property-based: random command lines give a run or a one-line error, and touch nothing ---------

class _WouldTrain(Exception):
    """Raised instead of building a Run: the command line was accepted (a run would start)."""


def _refuse_to_train(*args, **kw):
    raise _WouldTrain


# Most values parse (so that bad combinations reach build and the folder checks); one branch in
# seven or so is text argparse refuses.
_JUNK_TEXT = st.sampled_from(["abc", "", "0x10", "1e", " 3", "None", "--quiet", "1,2"])
_SMALL_INT = st.integers(-3, 40).map(str)
_INT_TEXT = st.one_of(_SMALL_INT, _SMALL_INT, _SMALL_INT, st.integers(-2 ** 70, 2 ** 70).map(str),
                      st.sampled_from(["0", "-1", "1_000", "100000"]), _JUNK_TEXT)
_FLOAT_TEXT = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.floats(-1, 2).map(repr),
                        st.floats(0, 1).map(repr), st.sampled_from(["nan", "inf", "-inf", "1e309", "-0", "0", "1",
                                                                     "0.5", "1e-9"]), _JUNK_TEXT)
_SHARES_TEXT = st.sampled_from(["uniform", "0.5,0.25,0.25", "1,0,0", "nan,0,1", "a,b,c", "", "0.5,0.5", "1e400,0,0",
                                "0.6, 0.3, 0.1", "-1,1,1"])
_FOLDERS = ("existing_run", "fresh", "empty_dir", "file", "under_file", "missing")


def _flag_values():
    """Every option of the parser with a strategy for its value text (None: a switch)."""
    out = {}
    for action in EX.parser()._actions:
        if not action.option_strings or action.option_strings[0] in ("-h", "--help"):
            continue
        flag = action.option_strings[0]
        if action.nargs == 0:
            out[flag] = None
        elif action.choices:
            out[flag] = st.sampled_from(list(action.choices) * 3 + ["", "none", "CEIL"])
        elif flag in ("--out", "--init"):
            out[flag] = st.sampled_from(_FOLDERS)
        elif flag == "--batch-shares":
            out[flag] = _SHARES_TEXT
        elif flag == "--set":
            out[flag] = st.sampled_from(["exec_cap=40", "exec_cap=0", "exec_cap", "nosuch=1", "batch_size=64",
                                         "known=('get_wood',)", "known=('chop',)", "rho_rate=2", "=", "heldout_states=x"])
        else:
            assert action.type in (int, float), flag  # a new kind of option: give it a strategy here
            out[flag] = _INT_TEXT if action.type is int else _FLOAT_TEXT
    return out


_FLAGS = _flag_values()


@st.composite
def _argv(draw):
    flags = draw(st.lists(st.sampled_from(sorted(_FLAGS)), max_size=7, unique=True))
    argv = []
    for flag in flags:
        argv.append(flag)
        if _FLAGS[flag] is not None:
            argv.append(draw(_FLAGS[flag]))
    return argv


@pytest.fixture(scope="module")
def cli_folders(tmp_path_factory):
    """An existing run folder (its config.json is what the default command line writes), an empty
    folder, a file, and names that do not exist yet."""
    base = tmp_path_factory.mktemp("fuzz")
    run = base / "existing_run"
    (run / "checkpoints" / "state").mkdir(parents=True)
    cfg = EX.build(EX.parser().parse_args(["--out", str(run)]))[0]
    (run / "config.json").write_text(json.dumps({"config": CK.config_dict(cfg)}))
    (run / "metrics.csv").write_text("seed,requests\n0,0\n")
    (base / "empty_dir").mkdir()
    (base / "file").write_text("not a folder\n")
    return base


def _paths(base, n):
    return {"existing_run": base / "existing_run", "fresh": base / f"fresh{n}", "empty_dir": base / "empty_dir",
            "file": base / "file", "under_file": base / "file" / "run", "missing": base / f"missing{n}"}


def cli_outcome(argv):
    """(exit status, or None where a run would start; stderr) of ``EX.main(argv)`` with Run
    replaced by _refuse_to_train; any exception other than argparse's exit escapes."""
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        mp.setattr(TR, "Run", _refuse_to_train)
        try:
            rc = EX.main(argv)
        except SystemExit as e:  # argparse: a bad type or choice
            rc = e.code
            assert rc == 2 and "error:" in err.getvalue().strip().splitlines()[-1], err.getvalue()
            return rc, err.getvalue()
        except _WouldTrain:
            return None, err.getvalue()
    lines = err.getvalue().strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: "), (rc, err.getvalue())
    return rc, err.getvalue()


_calls = itertools.count()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(argv=_argv())
def test_random_command_lines_give_a_run_or_a_one_line_error_and_touch_nothing(argv, cli_folders):
    """A run that would start (Run is never built here) is fine; so is exit status 2 with one
    line on stderr ("error: ...", or argparse's usage and error); nothing else, and no file under
    the folders changes, whatever --out and --init name."""
    paths = _paths(cli_folders, next(_calls))
    argv = ["--out", "fresh"] + argv  # a later --out wins; none falls back to runs/ in the working folder
    argv = [str(paths[a]) if prev in ("--out", "--init") and a in paths else a for prev, a in zip([None] + argv, argv)]
    before = _snapshot(str(cli_folders))
    cli_outcome(argv)
    assert _snapshot(str(cli_folders)) == before  # nothing written, nothing created
    assert not os.path.exists(paths["fresh"]) and not os.listdir(paths["empty_dir"])


KNOWN_BAD_CLI = [["--key", str(2 ** 64)], ["--out", "file"], ["--out", "under_file"], ["--init", "missing", "--setting", "env_adapt"]]


# Found by the fuzz or next to it (fixed in experiment.py for issue #11): a --key outside 64 bits
# escaped as OverflowError; --out naming a file, and --init naming a folder without evaluated
# policies, were refused only after the Run was built (compiled), or not at all (a file as --out
# ended in FileExistsError).  Each must be refused before a Run is built.
@pytest.mark.parametrize("argv", KNOWN_BAD_CLI, ids=[" ".join(a) for a in KNOWN_BAD_CLI])
def test_known_bad_cli_input(argv, cli_folders):
    paths = _paths(cli_folders, next(_calls))
    argv = [str(paths[a]) if a in paths else a for a in argv]
    rc, _ = cli_outcome(argv)
    assert rc == 2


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


def test_the_command_line_without_arguments_is_the_apis_default_config():
    """One source of defaults: ``experiments/run.py`` with no arguments trains ``Config()`` with
    ``Config().values()``; --help names each default once."""
    from ceil_jax import Config
    config, values, opts = EX.build(EX.parser().parse_args([]))
    assert config == Config()
    assert values == Config().values()
    assert opts["setting"] == "scratch" and config.budget == EX.DEFAULT_BUDGET["scratch"]
    text = EX.parser().format_help()
    assert "(default: None)" not in text and text.count("(default: {") == 0
    assert "conversations per learner (default: 32)" in " ".join(text.split())


def test_set_reaches_every_config_field_without_an_option_of_its_own():
    from ceil_jax import Config
    build = lambda *a: EX.build(EX.parser().parse_args(list(a)))  # noqa: E731
    config = build("--set", "exec_cap=40", "known=('get_wood','make_stick')", "heldout_states=64")[0]
    assert config.exec_cap == 40 and config.known == ("get_wood", "make_stick") and config.heldout_states == 64
    assert config.replace(exec_cap=None, known=None, heldout_states=1024) == Config()
    # resolved with the preset like the options: an unset preset field still takes the preset's value
    assert build("--algo", "ceil", "--set", "replay_split=(0.6,0.3,0.1)")[0].batch_size == 192
    for args, words in [(("--set", "batch_size=64"), "one of: "),  # it has --batch-size
                        (("--set", "exec_cap"), "takes NAME=VALUE"),
                        (("--set", "exec_cap=0"), "exec_cap must be a positive integer")]:
        with pytest.raises(EX.RunError, match=words):
            build(*args)
    with pytest.raises(EX.RunError) as e:
        build("--set", "nosuch=1")
    assert "exec_cap" in str(e.value) and "batch_size" not in str(e.value).split("one of:")[1]
