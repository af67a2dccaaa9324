"""The experiment runner's refusals: bad input and damaged or complete checkpoints are refused
with a one-line error, and nothing in the run folder is touched."""
import json
import os

import pytest

from ceil_jax import cli as CLI

from ceil_jax import run_folder as RF
from cli_helpers import run_cli, snapshot_files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_bad_input_is_refused_and_destroys_nothing(pretrained, tmp_path, capsys):
    before = snapshot_files(pretrained)
    # an existing run without --resume
    assert run_cli("--algo", "ceil", "--budget", "96", "--out", pretrained) == 2
    assert "already holds a run" in capsys.readouterr().err
    # --budget 0
    assert run_cli("--budget", "0", "--out", str(tmp_path / "b0")) == 2
    assert "budget must be a positive integer" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "b0")
    # --resume without a run (a folder without config.json), and with a different configuration
    os.makedirs(tmp_path / "none")
    os.makedirs(tmp_path / "nothing")  # a folder without evaluated policies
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
    # --init-reset: only with --init, only what can be started afresh, each once
    for extra, words in [(("--init-reset", "rho"), "pass --init"),
                         (("--setting", "env_adapt", "--init", pretrained, "--init-success", "0.5", "--init-reset", "known"),
                          "--init-reset takes a comma-separated list of rho (each once), got 'known'"),
                         (("--setting", "env_adapt", "--init", pretrained, "--init-success", "0.5",
                           "--init-reset", "rho,rho"), "got 'rho,rho'")]:
        assert run_cli(*extra, "--out", str(tmp_path / "e5")) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err
        assert not os.path.exists(tmp_path / "e5")
    # --task: any task with subtasks from scratch, the two adaptation tasks for task_adapt, none for env_adapt
    assert CLI.build(CLI.parser().parse_args(["--task", "make_stick"]))[0].task == "make_stick"
    assert run_cli("--setting", "task_adapt", "--task", "make_stick", "--init", pretrained, "--out", str(tmp_path / "t2")) == 2
    assert "must be one of bake_beef, smelt_silver" in capsys.readouterr().err
    assert run_cli("--setting", "env_adapt", "--task", "bake_beef", "--init", pretrained, "--out", str(tmp_path / "t3")) == 2
    assert "not for --setting env_adapt" in capsys.readouterr().err
    # several processes: the three options together, checked, and only where jax.distributed started
    assert run_cli("--coordinator", "localhost:1234", "--out", str(tmp_path / "p1")) == 2
    assert "go together" in capsys.readouterr().err
    assert run_cli("--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "2",
                   "--out", str(tmp_path / "p2")) == 2
    assert "--process-id must be an integer in 0-1 (--num-processes 2), got 2" in capsys.readouterr().err
    assert run_cli("--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "1",
                   "--out", str(tmp_path / "p3")) == 2
    assert "this process runs alone; experiments/run.py starts jax.distributed" in capsys.readouterr().err
    assert not any(os.path.exists(tmp_path / p) for p in ("p1", "p2", "p3"))
    # unknown choices: argparse exits 2 naming the choices
    with pytest.raises(SystemExit) as e:
        run_cli("--algo", "dqn")
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err
    assert snapshot_files(pretrained) == before


def test_extend_refuses_what_it_cannot_continue_exactly(pretrained, tmp_path, capsys):
    """--extend needs a finished scratch run of the same arguments, a larger budget and a schedule
    that does not depend on the budget; each refusal is one line, before anything is built."""
    from cli_helpers import TINY, write_run_folder
    before = snapshot_files(pretrained)
    os.makedirs(tmp_path / "nothing")  # a folder without config.json
    same = ["--algo", "ceil", "--eval-every", "48"]
    decay = write_run_folder(tmp_path / "decay", [*same, "--budget", "96", "--beta-end", "0", "--beta-decay", "0.5", *TINY], [])
    frl = write_run_folder(tmp_path / "frl", ["--algo", "frl", "--eval-every", "48", "--budget", "96", *TINY], [])
    for folder in (decay, frl):
        open(os.path.join(folder, "summary.json"), "w").write("{}")
    unfinished = write_run_folder(tmp_path / "unfinished", [*same, "--budget", "96", *TINY], [])
    cases = [([*same, "--budget", "96", "--extend", pretrained], "must exceed the budget of the run"),
             ([*same, "--budget", "64", "--extend", pretrained], "must exceed the budget of the run"),
             ([*same, "--budget", "160", "--lr", "0.0003", "--extend", pretrained], "the arguments differ"),
             (["--algo", "hil", "--eval-every", "48", "--budget", "160", "--extend", pretrained], "algo 'ceil' there"),
             ([*same, "--budget", "160", "--key", "3", "--extend", pretrained], "key 0 there, 3 here"),
             ([*same, "--budget", "160", "--beta-end", "0", "--beta-decay", "0.5", "--extend", decay],
              "only a constant beta can be extended"),
             (["--algo", "frl", "--eval-every", "48", "--budget", "160", "--extend", frl], "frl cannot be extended"),
             ([*same, "--budget", "160", "--extend", unfinished], "has not finished"),
             ([*same, "--budget", "160", "--extend", str(tmp_path / "nothing")], "holds no run"),
             (["--setting", "env_adapt", "--init", pretrained, "--extend", pretrained], "cannot be extended")]
    for n, (argv, words) in enumerate(cases):
        out = str(tmp_path / f"out{n}")
        assert run_cli(*argv, "--out", out) == 2, argv
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, (argv, err)
        assert not os.path.exists(out)
    assert snapshot_files(pretrained) == before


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
    the folder untouched).  Its summary.json is removed first: a finished run is refused before
    its checkpoint is read, so these stand for runs stopped before they wrote it."""
    if os.path.exists(os.path.join(copy, "summary.json")):
        os.remove(os.path.join(copy, "summary.json"))
    before = snapshot_files(copy)
    capsys.readouterr()
    rc = run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume", "--out", copy)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: --resume: checkpoint"), err
    assert snapshot_files(copy) == before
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
    before = snapshot_files(copy)
    rc = run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume", "--out", copy)
    assert rc == 2 and "complete" in capsys.readouterr().err
    assert snapshot_files(copy) == before


# --- issue 46: what a new user tripped over ------------------------------------------------------

@pytest.mark.parametrize("flag, field", [("--eval-every", "eval_every"), ("--target-every", "target_every"),
                                         ("--checkpoint-every", "--checkpoint-every")])
def test_a_value_given_is_checked_by_its_own_rule_never_replaced_by_the_default(flag, field):
    """``--eval-every 0`` started the whole default run (0 read as "not given"), while -5 was
    refused: every value given is checked by the one rule of its field, 0 like -5."""
    for value in ("0", "-5"):
        with pytest.raises(RF.RunError, match=f"^{field} must be a positive integer, got {value}$"):
            CLI.build(CLI.parser().parse_args([flag, value]))
    config, _, opts = CLI.build(CLI.parser().parse_args([flag, "7"]))
    assert (opts["checkpoint_every"] if flag == "--checkpoint-every" else getattr(config, field)) == 7


def _no_run(monkeypatch):
    """Building a Run (and so compiling) fails the test: a refusal must come before it."""
    from ceil_jax import driver as DR

    def refused(*a, **k):
        raise AssertionError("a Run was built before the refusal")
    monkeypatch.setattr(DR, "Run", refused)


def test_every_path_an_option_names_is_checked_for_existence_and_kind_first(pretrained, tmp_path, capsys,
                                                                            monkeypatch):
    """A missing --init file was called a run folder ("choose its snapshot with --init-success");
    each path an option names is checked for existence and kind, in one line, before a Run is
    built."""
    _no_run(monkeypatch)
    afile = tmp_path / "notes.txt"
    afile.write_text("not a run\n")
    nope = str(tmp_path / "policies" / "nope.npz")
    cases = [(["--setting", "env_adapt", "--init", nope], ["--init", "no such file or folder"], "--init-success"),
             (["--setting", "env_adapt", "--init", nope, "--init-success", "0.5"], ["no such file or folder"], "lanes"),
             (["--budget", "160", "--extend", str(tmp_path / "gone")], ["--extend", "no such folder"], "config.json"),
             (["--budget", "160", "--extend", str(afile)], ["--extend", "is a file, not a run folder"], "config.json"),
             (["--resume", "--out", str(tmp_path / "gone")], ["--resume", "no such folder"], "config.json"),
             (["--out", str(afile)], ["--out", "is a file, not a folder"], "already"),
             (["--out", str(afile / "run")], ["--out", "is a file, not a folder"], "already"),
             (["--out", ""], ["--out", "names no path"], "already")]
    for argv, words, not_said in cases:
        out = [] if "--out" in argv else ["--out", str(tmp_path / "new")]
        assert run_cli(*argv, *out) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and all(w in err for w in words) and not_said not in err, (argv, err)
    assert not os.path.exists(tmp_path / "new")


def test_a_finished_runs_refusals_name_extend_and_say_nothing_else(pretrained, tmp_path, capsys, caplog):
    """--resume of a finished run, with its arguments or a larger --budget, is refused naming
    --extend (what continues it), before anything is built; orbax's read_only WARNING lines,
    which told a user nothing, are gone from the checkpoint reads."""
    import logging
    import shutil

    from ceil_jax import checkpoint as CK
    copy = str(tmp_path / "copy")
    shutil.copytree(pretrained, copy)
    before = snapshot_files(copy)
    same = ["--algo", "ceil", "--eval-every", "48", "--resume", "--out", copy]
    for budget, words in (("96", "is complete"), ("160", "budget 96 there, 160 here")):
        assert run_cli("--budget", budget, *same) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err and f"--extend {copy}" in err, err
    assert snapshot_files(copy) == before
    ckdir = os.path.join(copy, "checkpoints", "state")
    with caplog.at_level(logging.WARNING):
        assert CK.steps(ckdir) and CK.read_meta(ckdir)["config"]["budget"] == 96
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
