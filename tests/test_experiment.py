"""The experiment runner (experiments/run.py): outputs of every algorithm and setting, exact
resume, adaptation from a checkpoint, and bad input refused without touching anything."""
import csv
import json
import os
import subprocess
import sys

import pytest

from ceil_jax import checkpoint as CK
from ceil_jax import experiment as EX
from ceil_jax import training as TR

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["--worlds", "4", "--chunk", "8", "--batch-size", "16", "--replay-capacity", "4096", "--eval-layouts", "4",
        "--seeds", "1", "--quiet"]
OUTPUTS = ("config.json", "metrics.csv", "summary.json", "curves.png", "levels.png", "checkpoints")


def run_cli(*args):
    return EX.main(list(args) + TINY)


def check_outputs(out, budget):
    for name in OUTPUTS:
        assert os.path.exists(os.path.join(out, name)), name
    with open(os.path.join(out, "metrics.csv")) as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == EX.METRIC_COLUMNS
        rows = list(reader)
    assert rows and float(rows[0]["requests"]) == 0 and float(rows[-1]["requests"]) >= budget
    summ = json.load(open(os.path.join(out, "summary.json")))
    assert 0.0 <= summ["final_success"]["mean"] <= 1.0 and summ["compile_s"] > 0
    cfg = json.load(open(os.path.join(out, "config.json")))
    assert cfg["versions"]["jax"] and cfg["config"]["budget"] == budget
    return rows, cfg


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "scratch-ceil")
    assert run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--out", out) == 0
    return out


def test_scratch_run_writes_every_output(pretrained):
    rows, cfg = check_outputs(pretrained, 96)
    assert cfg["setting"] == "scratch" and cfg["config"]["teacher"] == "top_down"
    assert os.listdir(os.path.join(pretrained, "checkpoints", "state"))
    assert os.path.exists(os.path.join(pretrained, "checkpoints", "evals", "index.jsonl"))


@pytest.mark.parametrize("algo", ["ahil", "hil", "fil", "frl"])
def test_cli_smoke_every_algorithm(algo, tmp_path):
    out = str(tmp_path / algo)
    assert run_cli("--algo", algo, "--budget", "64", "--eval-every", "32", "--out", out) == 0
    check_outputs(out, 64)


@pytest.mark.parametrize("setting, task", [("env_adapt", None), ("task_adapt", "bake_beef"),
                                           ("task_adapt", "smelt_silver")])
def test_adaptation_settings_start_from_the_checkpoint(setting, task, pretrained, tmp_path):
    out = str(tmp_path / setting)
    extra = ["--task", task] if task else []
    assert run_cli("--setting", setting, *extra, "--init", pretrained, "--budget", "64", "--out", out) == 0
    rows, cfg = check_outputs(out, 64)
    assert cfg["config"]["teacher"] == "performance"  # the paper's adaptation teacher
    assert cfg["config"]["layout"] == ("shifted" if setting == "env_adapt" else "train")
    assert cfg["config"]["task"] == (task or "bake_pork")
    assert cfg["init_policy"]["requests"] == 0  # --init-success 0: the first evaluated policy


def test_init_success_picks_the_first_policy_reaching_the_rate(pretrained, tmp_path):
    with pytest.raises(EX.RunError, match="reached success 0.99"):
        EX.pick_init(pretrained, 0.99)
    path, info = EX.pick_init(pretrained, 0.0)
    assert info["requests"] == 0 and os.path.exists(path)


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
    assert run_cli("--setting", "env_adapt", "--init", str(tmp_path / "nothing"), "--out", str(tmp_path / "e2")) == 2
    assert "no evaluated policies" in capsys.readouterr().err
    # unknown choices: argparse exits 2 naming the choices
    with pytest.raises(SystemExit) as e:
        run_cli("--algo", "dqn")
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err
    assert _snapshot(pretrained) == before


def test_resume_with_a_corrupt_checkpoint_fails_cleanly(pretrained, tmp_path, capsys):
    import shutil
    copy = str(tmp_path / "copy")
    shutil.copytree(pretrained, copy)
    state = os.path.join(copy, "checkpoints", "state")
    for root, _, files in os.walk(state):
        for f in files:
            if "meta" not in root:
                with open(os.path.join(root, f), "wb") as fh:
                    fh.write(b"garbage")
    before = _snapshot(copy)
    assert run_cli("--algo", "ceil", "--budget", "96", "--eval-every", "48", "--resume", "--out", copy) == 2
    assert "--resume" in capsys.readouterr().err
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
    cfg = Config(algo="ceil", teacher="performance", n_worlds=4, chunk=8, batch_size=16, replay_capacity=4096,
                 eval_layouts=4, seeds=2)
    run = TR.Run(cfg, jax.random.PRNGKey(42))
    fresh = jax.tree.map(np.array, run.learner.params)
    # make the snapshot's known set and rho differ from a fresh learner's for sure
    data["known"] = ~np.asarray(run.learner.proto.known[0])
    data["rho"] = np.linspace(0.1, 0.9, data["rho"].shape[0]).astype(np.float32)
    path = os.path.join(str(os.path.dirname(pretrained)), "edited_snapshot.npz")
    np.savez(path, **data)
    EX.load_init(run, path)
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
                                   "micro_step", "--margin-over", "all"])
    cfg = EX.build(args)[0]
    assert (cfg.intention_input, cfg.norm, cfg.beta, cfg.beta_end, cfg.beta_decay, cfg.td_corrected) == \
        ("late", "none", 0.5, 0.0, 0.5, True)
    assert (cfg.grad_clip, cfg.batch_shares, cfg.update_unit, cfg.margin_over) == \
        (3.0, (0.6, 0.2, 0.2), "micro_step", "all")
    plain = EX.build(EX.parser().parse_args(["--algo", "ahil"]))[0]
    preset = EX.PRESET_FIELDS["default"]
    assert all(getattr(plain, k) == (tuple(v) if isinstance(v, tuple) else v) for k, v in preset.items())
    paper = EX.build(EX.parser().parse_args(["--algo", "ahil", "--preset", "paper"]))[0]
    assert all(getattr(paper, k) == v for k, v in EX.PRESET_FIELDS["paper"].items())
