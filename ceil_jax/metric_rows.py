"""A run's metric rows: the names of the acting chunk's statistics (``STAT_NAMES``, the order of
``training``'s act stats and of the driver's counters), the columns of a metric row
(``metric_columns``, with ``DO_COLUMNS`` and ``CALIB_PARTS``), and one row built from the
driver's counters at an evaluation of a lane (``metric_row``, what ``driver.Run`` records).  The names
are importable from ``training`` too, where they were before issue 47's split."""
from __future__ import annotations

import numpy as np

from . import tasks as T
from .learner import DIAG_NAMES, LOSS_NAMES

# act's per-lane chunk statistics, in the order of its stats [L, STAT_NAMES] (built from a dict of
# these names; the driver reads them back by name): episodes ended, of them successful, their
# requests, cost and primitive steps; requests made (instructive + evaluative + frl's rewards), of
# them instructive and evaluative; micro-steps taken; evaluative requests the teacher judged correct.
# Then the [do] decision's diagnostics (SPEC 7c), over the talking decisions where [do] is legal:
# their count, of them where the classifier's mask is open, of those where the greedy decision is
# [do], and the sums of Q([do]) - max talking Q where the mask is open and over all of them.
STAT_NAMES = ("episodes", "successes", "episode_requests", "episode_cost", "episode_steps", "requests",
              "instructive", "evaluative", "micro_steps", "accepted", "do_legal", "do_open", "do_greedy",
              "do_q_gap_open", "do_q_gap")


def metric_columns() -> tuple[str, ...]:
    return (("lane", "requests", "episodes", "primitive_steps", "micro_steps", "updates", "eval_success",
             "eval_root_primitive_share", "train_success", "requests_per_episode", "cost_per_episode",
             "live_accuracy", "instructive_requests", "evaluative_requests", "heldout_nav_accuracy",
             "heldout_other_accuracy", "beta")
            + tuple(f"level_{x}" for x in ("I", "II", "III", "IV"))
            + tuple(f"loss_{n}" for n in LOSS_NAMES) + DIAG_NAMES
            + tuple(f"rho_{n}" for n in T.NAMES) + ("executions", "exec_success")
            + tuple(f"executions_{n}" for n in T.NAMES) + tuple(f"exec_success_{n}" for n in T.NAMES)
            + DO_COLUMNS + ("calib_main_estimate", "calib_main_success")
            + tuple(f"calib_{part}_{n}" for part in CALIB_PARTS for n in T.NAMES)
            + ("recycled_units", "wall_s"))


# [do]'s diagnostics since the previous point (SPEC 7c; STAT_NAMES' do_*): talking decisions where
# [do] was legal, the share of them where the classifier's mask was open, the share of those where
# the greedy decision was [do], and the mean of Q([do]) - max talking Q where the mask was open and
# over all of them.
DO_COLUMNS = ("do_legal", "do_mask_open_share", "do_argmax_share", "do_q_gap_open", "do_q_gap")
# Calibration at each evaluation (evaluation.Evaluation.calibration), per task over the instances
# the greedy episodes pushed: the mean estimate where pushed, the share completed, their count.
CALIB_PARTS = ("estimate", "success", "pushes")


def metric_row(lane, measured, req, host, counters: dict, beta) -> dict:
    """The metric row of ``lane`` at an evaluation: ``measured`` its evaluation (``driver.Run``'s
    ``_evaluations``: unseen success, root primitive share, held-out accuracies, the main task's
    mean estimate, the calibration sums), ``req`` [L] requests, ``host`` the learner's updates,
    rho and world steps on the host, ``counters`` the driver's (``Run.counters``: the lane's acc_*
    since its previous point, tot_stats since the start), ``beta`` its follow-the-teacher
    probability now.  Its keys are ``metric_columns()``'s."""
    rate = float(measured[0])
    acc = dict(zip(STAT_NAMES, counters["acc_stats"][lane]))  # since the previous point
    tot = dict(zip(STAT_NAMES, counters["tot_stats"][lane]))  # since the start
    ep = max(acc["episodes"], 1.0)
    nupd = counters["acc_updates"][lane]
    row = {"lane": lane, "requests": int(req[lane]), "episodes": int(tot["episodes"]),
           "primitive_steps": int(host["steps"][lane].sum() + tot["episode_steps"]),
           "micro_steps": int(tot["micro_steps"]), "updates": int(host["updates"][lane]),
           "eval_success": rate, "eval_root_primitive_share": float(measured[1]),
           "train_success": acc["successes"] / ep if acc["episodes"] else float("nan"),
           "requests_per_episode": acc["episode_requests"] / ep if acc["episodes"] else float("nan"),
           "cost_per_episode": acc["episode_cost"] / ep if acc["episodes"] else float("nan"),
           "live_accuracy": acc["accepted"] / acc["instructive"] if acc["instructive"] else float("nan"),
           "instructive_requests": int(acc["instructive"]), "evaluative_requests": int(acc["evaluative"]),
           "beta": float(beta)}
    row["heldout_nav_accuracy"], row["heldout_other_accuracy"] = float(measured[2]), float(measured[3])
    lv = counters["acc_levels"][lane]
    for i, name in enumerate(("I", "II", "III", "IV")):
        row[f"level_{name}"] = int(lv[i])
    for i, name in enumerate(tuple(f"loss_{n}" for n in LOSS_NAMES) + DIAG_NAMES):
        row[name] = counters["acc_losses"][lane, i] / nupd if nupd else float("nan")
    rho = host["rho"][lane]
    for i, name in enumerate(T.NAMES):
        row[f"rho_{name}"] = float(rho[i])
    n_exec, n_ok = counters["acc_execs"][lane]
    row["executions"] = int(n_exec.sum())
    row["exec_success"] = float(n_ok.sum() / n_exec.sum()) if n_exec.sum() else float("nan")
    for i, name in enumerate(T.NAMES):
        row[f"executions_{name}"] = int(n_exec[i])
    for i, name in enumerate(T.NAMES):
        row[f"exec_success_{name}"] = float(n_ok[i] / n_exec[i]) if n_exec[i] else float("nan")
    n_do, n_open = acc["do_legal"], acc["do_open"]
    row["do_legal"] = int(n_do)
    row["do_mask_open_share"] = n_open / n_do if n_do else float("nan")
    row["do_argmax_share"] = acc["do_greedy"] / n_open if n_open else float("nan")
    row["do_q_gap_open"] = acc["do_q_gap_open"] / n_open if n_open else float("nan")
    row["do_q_gap"] = acc["do_q_gap"] / n_do if n_do else float("nan")
    row["calib_main_estimate"], row["calib_main_success"] = float(measured[4]), rate
    est, won, pushes = np.asarray(measured[5:], float).reshape(3, T.N_TASKS)
    for i, name in enumerate(T.NAMES):
        row[f"calib_estimate_{name}"] = est[i] / pushes[i] if pushes[i] else float("nan")
        row[f"calib_success_{name}"] = won[i] / pushes[i] if pushes[i] else float("nan")
        row[f"calib_pushes_{name}"] = int(pushes[i]) if np.isfinite(pushes[i]) else 0
    row["recycled_units"] = int(counters["acc_recycled"][lane])
    row["wall_s"] = counters["wall_s"] + counters["compile_s"]
    return row
