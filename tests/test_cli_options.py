"""The experiment runner's options: flags reach the Config, unset ones take the preset, the
command line without arguments is the API's default Config, --set reaches every other field,
and random command lines give a run or a one-line error and touch nothing."""
import contextlib
import io
import itertools
import json
import os

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import jax
import numpy as np

from ceil_jax import checkpoint as CK
from ceil_jax import config as C
from ceil_jax import cli as CLI
from ceil_jax import run_folder as RF
from ceil_jax import experiment as EX
from ceil_jax import snapshots as SN
from ceil_jax import training as TR
from ceil_jax import driver as DR
from cli_helpers import snapshot_files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_spec_6b_flags_reach_the_config_and_unset_ones_take_the_preset():
    args = CLI.parser().parse_args(["--algo", "ahil", "--intention-input", "late", "--norm", "none", "--beta", "0.5",
                                   "--beta-end", "0", "--beta-decay", "0.5", "--td-corrected", "yes",
                                   "--grad-clip", "3", "--batch-shares", "0.6,0.2,0.2", "--update-unit",
                                   "micro_step", "--margin-over", "all", "--exec-cap-scale", "2.5"])
    cfg = CLI.build(args)[0]
    assert cfg.exec_cap_scale == 2.5 and CLI.build(CLI.parser().parse_args([]))[0].exec_cap_scale is None
    assert (cfg.intention_input, cfg.norm, cfg.beta, cfg.beta_end, cfg.beta_decay, cfg.td_corrected) == \
        ("late", "none", 0.5, 0.0, 0.5, True)
    assert (cfg.grad_clip, cfg.batch_shares, cfg.update_unit, cfg.margin_over) == \
        (3.0, (0.6, 0.2, 0.2), "micro_step", "all")
    plain = CLI.build(CLI.parser().parse_args(["--algo", "ahil"]))[0]
    preset = CLI.Config.preset_fields("default", "ahil")
    assert preset["batch_size"] == 192 and preset["margin_over"] == "wrong"  # the per-algorithm part
    assert all(getattr(plain, k) == v for k, v in preset.items())
    paper = CLI.build(CLI.parser().parse_args(["--algo", "ahil", "--preset", "paper"]))[0]
    assert all(getattr(paper, k) == v for k, v in C.PRESET_TABLE["paper"]["fields"].items())
    hil = CLI.build(CLI.parser().parse_args(["--algo", "hil"]))[0]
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
    for action in CLI.parser()._actions:
        if not action.option_strings or action.option_strings[0] in ("-h", "--help"):
            continue
        flag = action.option_strings[0]
        if action.nargs == 0:
            out[flag] = None
        elif action.choices:
            out[flag] = st.sampled_from(list(action.choices) * 3 + ["", "none", "CEIL"])
        elif flag in ("--out", "--init", "--extend"):
            out[flag] = st.sampled_from(_FOLDERS)
        elif flag == "--batch-shares":
            out[flag] = _SHARES_TEXT
        elif flag == "--sweep":
            out[flag] = st.sampled_from(["cost_wrong=0.05,0.5", "cost_wrong=-1,1", "lr=1e-3", "nosuch=1,2", "cost_wrong",
                                         "cost_wrong=a,b", "eps_do=0.5,0.5", "=", "margin=1e400"])
        elif flag == "--init-reset":
            out[flag] = st.sampled_from(["rho", "rho,rho", "known", "rho,known", "", ",", "RHO"])
        elif flag == "--coordinator":
            out[flag] = st.sampled_from(["localhost:1234", "localhost", "localhost:70000", "", ":1", "a:b", "10.0.0.1:0"])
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
    cfg = CLI.build(CLI.parser().parse_args(["--out", str(run)]))[0]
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
        mp.setattr(DR, "Run", _refuse_to_train)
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
    the folders changes, whatever --out, --init and --extend name."""
    paths = _paths(cli_folders, next(_calls))
    argv = ["--out", "fresh"] + argv  # a later --out wins; none falls back to runs/ in the working folder
    argv = [str(paths[a]) if prev in ("--out", "--init", "--extend") and a in paths else a
            for prev, a in zip([None] + argv, argv)]
    before = snapshot_files(str(cli_folders))
    cli_outcome(argv)
    assert snapshot_files(str(cli_folders)) == before  # nothing written, nothing created
    assert not os.path.exists(paths["fresh"]) and not os.listdir(paths["empty_dir"])


def test_a_value_given_as_an_option_reaches_choose_unchanged_and_a_probe_reads_the_runs(tmp_path, monkeypatch):
    """--tau 0.7 (ceil's preset says 0.3): every decision ``choose`` takes in the run sees 0.7
    (as float32), config.json writes it as given, and ``snapshots.run_config``, what the probes
    read a run folder with, gives the run's values, every one of them."""
    seen = set()
    real = TR.choose

    def spy(q, logit, legal, values, *a, **kw):
        jax.debug.callback(lambda t: seen.add(float(t)), values.tau)
        return real(q, logit, legal, values, *a, **kw)

    monkeypatch.setattr(TR, "choose", spy)
    out = str(tmp_path / "run")
    # an odd world count: a program compiled for this test alone, so the spy is traced
    assert EX.main(["--algo", "ceil", "--tau", "0.7", "--budget", "96", "--eval-every", "96", "--worlds", "3",
                    "--chunk", "8", "--batch-size", "16", "--replay-capacity", "1024", "--eval-layouts", "2",
                    "--quiet", "--set", "heldout_states=16", "--out", out]) == 0
    assert seen == {float(np.float32(0.7))}
    saved = json.load(open(os.path.join(out, "config.json")))
    assert saved["values"]["tau"] == 0.7 and saved["values"]["cost_correct"] == 0.01  # as written, no float32 noise
    config, values = SN.run_config(out)
    assert (config.algo, config.n_worlds) == ("ceil", 3)
    want = C.Config(algo="ceil").values(tau=0.7)
    assert values.as_dict() == want.as_dict() and float(values.tau) == float(np.float32(0.7))
    assert float(C.Config(algo="ceil").values().tau) == float(np.float32(0.3))  # the preset's, which the run overrode


KNOWN_BAD_CLI = [["--key", str(2 ** 64)], ["--out", "file"], ["--out", "under_file"], ["--init", "missing", "--setting", "env_adapt"],
                 ["--seeds", "4323197031"], ["--seeds", "1024", "--sweep", "lr=0.001,0.002"],
                 ["--first-seed", "-1"], ["--first-seed", str(2 ** 31 - 1), "--seeds", "2"],
                 ["--extend", "existing_run", "--budget", "600000"], ["--extend", "file"]]


# Found by the fuzz or next to it (fixed in experiment.py for issue #11): a --key outside 64 bits
# escaped as OverflowError; --out naming a file, and --init naming a folder without evaluated
# policies, were refused only after the Run was built (compiled), or not at all (a file as --out
# ended in FileExistsError).  Each must be refused before a Run is built.  Session 15's fuzz found
# --seeds 4323197031 accepted and a MemoryError building its lanes: seeds (x swept values) are now
# at most config.MAX_LANES.
@pytest.mark.parametrize("argv", KNOWN_BAD_CLI, ids=[" ".join(a) for a in KNOWN_BAD_CLI])
def test_known_bad_cli_input(argv, cli_folders):
    paths = _paths(cli_folders, next(_calls))
    argv = [str(paths[a]) if a in paths else a for a in argv]
    rc, _ = cli_outcome(argv)
    assert rc == 2



def test_the_command_line_without_arguments_is_the_apis_default_config():
    """One source of defaults: ``experiments/run.py`` with no arguments trains ``Config()`` with
    ``Config().values()``; --help names each default once."""
    from ceil_jax import Config
    config, values, opts = CLI.build(CLI.parser().parse_args([]))
    assert config == Config()
    assert values == Config().values()
    assert opts["setting"] == "scratch" and config.budget == CLI.DEFAULT_BUDGET["scratch"]
    text = CLI.parser().format_help()
    assert "(default: None)" not in text and text.count("(default: {") == 0
    assert "conversations per learner (default: 32)" in " ".join(text.split())


def test_set_reaches_every_config_field_without_an_option_of_its_own():
    from ceil_jax import Config
    build = lambda *a: CLI.build(CLI.parser().parse_args(list(a)))  # noqa: E731
    config = build("--set", "exec_cap=40", "known=('get_wood','make_stick')", "heldout_states=64")[0]
    assert config.exec_cap == 40 and config.known == ("get_wood", "make_stick") and config.heldout_states == 64
    assert config.replace(exec_cap=None, known=None, heldout_states=1024) == Config()
    # resolved with the preset like the options: an unset preset field still takes the preset's value
    assert build("--algo", "ceil", "--set", "replay_split=(0.6,0.3,0.1)")[0].batch_size == 192
    for args, words in [(("--set", "batch_size=64"), "one of: "),  # it has --batch-size
                        (("--set", "exec_cap"), "takes NAME=VALUE"),
                        (("--set", "exec_cap=0"), "exec_cap must be a positive integer")]:
        with pytest.raises(RF.RunError, match=words):
            build(*args)
    with pytest.raises(RF.RunError) as e:
        build("--set", "nosuch=1")
    assert "exec_cap" in str(e.value) and "batch_size" not in str(e.value).split("one of:")[1]


def test_every_config_field_has_a_way_in_and_every_flag_of_the_table_sets_its_own_field():
    """Issue 47: each Config field is set by its own option (a row of cli_flags.FIELD_FLAGS) or by
    --set FIELD=VALUE (the layouts by --setting), so a field added to a concern later is never
    without a way in; each row is a real field, and its option sets that field and no other."""
    from ceil_jax import cli_flags as F
    parse = CLI.parser().parse_args
    assert set(F.FLAGS) <= set(C.FIELDS), set(F.FLAGS) - set(C.FIELDS)
    assert not set(F.FLAGS) & CLI.SET_FIELDS and "layout" not in set(F.FLAGS) | CLI.SET_FIELDS
    assert set(F.FLAGS) | CLI.SET_FIELDS | {"layout"} == set(C.FIELDS)
    options = {s for action in CLI.parser()._actions for s in action.option_strings}
    base = F.field_values(parse([]))
    for name, row in F.FLAGS.items():
        assert F.flag_of(name) in options, name
        if row.choices:
            text = next(c for c in row.choices if (row.read(c) if row.read else c) != base[name])
        else:
            text = "0.5,0.25,0.25" if name == "batch_shares" else "7"
        given = F.field_values(parse([F.flag_of(name), text]))
        assert {k for k in given if given[k] != base[k]} == {name}, (name, text)
    default = C.Config()
    for name in sorted(CLI.SET_FIELDS):  # each reaches the fields, and Config takes its default value back
        value = getattr(default, name)
        args = parse(["--set", f"{name}={value!r}"])
        assert CLI._fields(args)[name] == value and CLI.build(args)[0] == default, name
    assert {"exec_cap", "learning_starts", "heldout_states"} <= CLI.SET_FIELDS  # (fields without an option)
    assert CLI.build(parse(["--setting", "env_adapt", "--init", "x"]))[0].layout == "shifted"


@pytest.mark.parametrize("argv, says", [
    (["--sweep", "nosuch=1,2"], "NAME one of: cost_correct"),
    (["--sweep", "cost_wrong"], "NAME=V1,V2"),
    (["--sweep", "cost_wrong=a,b"], "numbers separated by commas"),
    (["--sweep", "cost_wrong=0.1,-1"], "cost_wrong must be >= 0"),
    (["--sweep", "tau=0.5,0.5"], "each value once"),
    (["--sweep", "cost_wrong=0.1,0.2", "--cost-wrong", "0.3"], "give one"),
])
def test_a_bad_sweep_is_refused_naming_what_is_allowed(argv, says, cli_folders):
    rc, err = cli_outcome(["--out", str(_paths(cli_folders, next(_calls))["fresh"])] + argv)
    assert rc == 2 and says in err, err


def test_help_names_the_docs_it_means_and_every_options_default():
    """--help cited "SPEC 7", "(P)" and a README section that does not exist, showed no default
    for --algo, --key or the costs, and headed a group with a 15-line block of preset values:
    now it names docs files and sections, and each option says its default, the preset's per
    preset where the --preset sets it."""
    ap = CLI.parser()
    text = ap.format_help()
    for gone in ("SPEC", "README Results", "(P)", "README 'Performance'"):
        assert gone not in text, gone
    for doc in ("docs/usage.md", "docs/presets.md", "docs/design.md, section 7b", "docs/performance.md"):
        assert doc in text, doc
    fmt = ap._get_formatter()
    for action in ap._actions:
        if action.option_strings and action.option_strings[0] != "-h":
            entry = " ".join(fmt._format_action(action).split())
            assert "default:" in entry, entry
    flat = " ".join(text.split())
    assert "--algo {ceil,ahil,hil,fil,frl} the learner (docs/design.md, section 6) (default: ceil)" in flat
    assert "PRNG seed of the whole run (default: 0)" in flat and "(default: 0.2)" in flat  # --key, --cost-evaluate
    assert "(default: off)" in flat  # a switch
    # the preset's values, as config.PRESET_TABLE holds them
    assert "records per update (default: the preset's: ceil/ahil 192, others 128 under default; 128 under paper)" in flat
    assert "Adam's learning rate (default: the preset's: 0.001 under default; ceil/ahil 5e-05, others 0.0001 under " \
           "paper)" in flat
    assert C.PRESET_TABLE["paper"]["values"]["ceil"]["lr"] == 5e-5 and C.PRESET_TABLE["default"]["fields"]["norm"] \
        == "layer" and "(default: the preset's: layer under default; none under paper)" in flat
    headers = [g.title for g in ap._action_groups]
    assert all(len(h) < 100 for h in headers), headers


def test_a_bad_choice_is_one_line():
    """A choice or type argparse refuses printed 44 lines of usage before its one line."""
    for argv, words in ((["--algo", "ceill"], "invalid choice: 'ceill'"), (["--seeds", "two"], "invalid int value")):
        rc, err = cli_outcome(argv)
        assert rc == 2 and err.count("\n") == 1 and err.startswith("error: argument ") and words in err, err


def test_source_commit_names_this_checkouts_commit_and_none_outside_git(tmp_path, monkeypatch):
    """run_folder.source_commit: the 40-hex HEAD of the checkout the package is imported from
    (git's own answer), "+dirty" exactly when git reports changes under ceil_jax/; None when git
    cannot be run."""
    import re
    import subprocess
    from ceil_jax import run_folder as RF
    root = os.path.dirname(os.path.dirname(os.path.abspath(RF.__file__)))
    head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True)
    got = RF.source_commit()
    if head.returncode != 0:
        assert got is None
    else:
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--", "ceil_jax"], capture_output=True,
                               text=True).stdout.strip()
        assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", got) and got.startswith(head.stdout.strip())
        assert got.endswith("+dirty") == bool(dirty)
    monkeypatch.setenv("PATH", str(tmp_path))  # no git on the path
    assert RF.source_commit() is None
