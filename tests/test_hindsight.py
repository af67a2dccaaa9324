"""SPEC 7c's hindsight labels on hand-built conversations: every instance of an intention the
learner held gives one label when it is popped, at the state where it was pushed: 1 if it was
completed with no greedy mistake of the learner's and no failed execution inside it, else 0 (also
when it is unwound by a cap or cut by the episode's end).  The old rule (success_labels='outcomes',
SPEC 6) labels only the outcomes of [do]; its answer is checked beside each case."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import rules as R
from ceil_jax import tasks as T
from ceil_jax.config import Config
from hand_built import PORK_OBJECTS, stack, state, world

N = T.index
PRIM0, DO, DONE = P.PRIM0, P.DO, P.DONE
UP, PICKUP = PRIM0 + R.UP, PRIM0 + R.PICKUP
GET_WOOD, MAKE_STICK = N("get_wood"), N("make_stick")
VALUES = Config(preset="paper").values()


def on_tree():
    """make_stick's world: the agent stands on a tree (get_wood's a* is PICKUP; UP runs into the wall)."""
    return world(PORK_OBJECTS, (1, 1), task="make_stick")


@functools.lru_cache(maxsize=None)
def _stepper(algo="ceil", **kw):
    """A one-world make_stick protocol; SPEC 7c's labels as written (the teacher's judge, no own
    episodes: the default recipe's own episodes are chosen by the start layout's hash) unless ``kw``
    names them."""
    kw.setdefault("beta", 1.0)
    kw.setdefault("hindsight_judge", "teacher")
    kw.setdefault("own_episodes", 0.0)
    cfg = Config(algo=algo, teacher="top_down", task="make_stick", n_worlds=1, bank_size=2, exec_cap=2, **kw)
    proto = P.make(cfg)
    return proto, jax.jit(proto.micro_step)


def _run(script, algo="ceil", **kw):
    """Scripted (decision, greedy decision, gate) per step from make_stick alone on the stack;
    the hindsight emission of each step (world 0) and every step's emission."""
    proto, step = _stepper(algo, **kw)
    s = state(proto, stack([on_tree()]))
    ems = []
    for i, (u, g, gate) in enumerate(script):
        s, em = step(s, jnp.asarray([u], jnp.int32), jnp.asarray([gate]), jax.random.PRNGKey(i), VALUES, None,
                     jnp.asarray([g], jnp.int32))
        ems.append(jax.device_get(em))
    return ems


def _labels(ems):
    """[(step, stack slot, intention, label)] of every hindsight label emitted."""
    out = []
    for t, em in enumerate(ems):
        h = em.hindsight
        for k in np.flatnonzero(h.valid[0]):
            out.append((t, int(k), int(h.intention[0, k]), float(h.label[0, k])))
    return out


def _outcomes(ems):
    return [(t, int(em.outcome.intention[0]), float(em.outcome.score[0])) for t, em in enumerate(ems)
            if em.outcome.valid[0]]


def test_a_clean_subtree_gives_1_where_it_was_pushed():
    ems = _run([(GET_WOOD, GET_WOOD, False), (PICKUP, PICKUP, False), (DONE, DONE, False)])
    assert _labels(ems) == [(2, 1, GET_WOOD, 1.0)]
    h = ems[2].hindsight
    # the state where get_wood was pushed: the agent on the tree, the tree still there
    assert h.obs.agent[0, 1].tolist() == [1, 1] and h.obs.cells[0, 1, 1, 1] == R.OBJECT_ID["tree"]
    assert h.obs.inventory[0, 1, R.ITEM_ID["wood"]] == 0
    # the old rule: no [do], no label
    assert _outcomes(ems) == []


def test_a_rejected_greedy_decision_gives_0_to_every_entry_it_was_inside():
    # greedy UP under get_wood: the teacher rejects it (a* is PICKUP) and beta 1 applies its answer
    ems = _run([(GET_WOOD, GET_WOOD, False), (UP, UP, False), (DONE, DONE, False)])
    assert _labels(ems) == [(2, 1, GET_WOOD, 0.0)]
    assert ems[1].instructive[0] == 1 and ems[1].accepted[0] == 0
    assert _outcomes(ems) == []


def test_an_explored_wrong_decision_whose_greedy_alternative_was_accepted_gives_1():
    # the learner took UP by exploration, its greedy decision was PICKUP (accepted): no mistake
    ems = _run([(GET_WOOD, GET_WOOD, False), (UP, PICKUP, False), (DONE, DONE, False)])
    assert _labels(ems) == [(2, 1, GET_WOOD, 1.0)]
    assert ems[1].accepted[0] == 0  # the teacher still counted the explored decision wrong
    # the same script judged by the decision taken (greedy = u) is a mistake
    ems = _run([(GET_WOOD, GET_WOOD, False), (UP, UP, False), (DONE, DONE, False)])
    assert _labels(ems) == [(2, 1, GET_WOOD, 0.0)]


def test_a_failed_inner_execution_gives_0_to_it_and_to_the_entries_below_it():
    # get_wood executed: UP, UP (into the wall) hit exec_cap 2; the cap unwinds get_wood (label 0)
    # and make_stick, below it, is no longer clean: pushed again, get_wood completes cleanly (1)
    # but make_stick's own label, when the episode's decision cap cuts it, is 0
    script = [(GET_WOOD, GET_WOOD, False), (DO, DO, True), (UP, UP, False), (UP, UP, False),
              (GET_WOOD, GET_WOOD, False), (PICKUP, PICKUP, False), (DONE, DONE, False)]
    ems = _run(script, decision_cap=7)
    assert _labels(ems) == [(3, 1, GET_WOOD, 0.0), (6, 0, MAKE_STICK, 0.0), (6, 1, GET_WOOD, 1.0)]
    assert ems[6].episode.valid[0]
    assert _outcomes(ems) == [(3, GET_WOOD, 0.0)]  # the old rule: the [do]'s outcome alone
    # an execution popped unsatisfied by the learner's own [done] fails too
    ems = _run([(GET_WOOD, GET_WOOD, False), (DO, DO, True), (DONE, DONE, False)])
    assert _labels(ems) == [(2, 1, GET_WOOD, 0.0)]
    assert _outcomes(ems) == [(2, GET_WOOD, 0.0)]


def test_a_successful_execution_keeps_its_entry_clean():
    ems = _run([(GET_WOOD, GET_WOOD, False), (DO, DO, True), (PICKUP, PICKUP, False), (DONE, DONE, False)])
    assert _labels(ems) == [(3, 1, GET_WOOD, 1.0)]
    assert _outcomes(ems) == [(3, GET_WOOD, 1.0)]


def test_entries_cut_by_the_episodes_end_give_0():
    # the decision cap (2) ends the episode with make_stick and a satisfied get_wood on the stack
    ems = _run([(GET_WOOD, GET_WOOD, False), (PICKUP, PICKUP, False)], decision_cap=2)
    assert _labels(ems) == [(1, 0, MAKE_STICK, 0.0), (1, 1, GET_WOOD, 0.0)]
    assert _outcomes(ems) == []


def test_hindsight_labels_enter_the_replay_as_outcome_records_and_only_for_the_classifier():
    ems = _run([(GET_WOOD, GET_WOOD, False), (PICKUP, PICKUP, False), (DONE, DONE, False)])
    em = jax.tree.map(lambda *x: np.stack(x), *ems)  # [steps, 1, ...]
    with_h = RB.from_emission(em, hindsight=True)
    out = with_h.kind == RB.OUTCOME
    assert int(out.sum()) == 1 and float(with_h.score[out][0]) == 1.0 and int(with_h.intention[out][0]) == GET_WOOD
    assert int(with_h.exec_id[out][0]) == -1
    assert int((RB.from_emission(em).kind == RB.OUTCOME).sum()) == 0  # success_labels='outcomes'
    # ahil labels the same way; hil, which has no classifier, emits none
    assert _labels(_run([(GET_WOOD, GET_WOOD, False), (PICKUP, PICKUP, False), (DONE, DONE, False)], "ahil")) == \
        [(2, 1, GET_WOOD, 1.0)]
    assert _labels(_run([(GET_WOOD, GET_WOOD, False), (PICKUP, PICKUP, False), (DONE, DONE, False)], "hil")) == []


def _evaluate(policy, n=32):
    from ceil_jax import evaluation as EV
    proto = P.make(Config(algo="ceil", n_worlds=8))
    return EV.make_evaluator(proto, policy, n)(None, jnp.asarray(np.ones(T.N_TASKS, bool)), EV.eval_keys(0, n),
                                                 jax.random.PRNGKey(0))


def test_calibration_compares_the_estimate_where_pushed_with_the_instances_label():
    """The evaluator's calibration (SPEC 7c): the expert executing bake_pork flat, reporting a
    fixed estimate 0.25, solves every layout: the main task's mean estimate at the start states is
    0.25 and its row holds 0.25 x n, n completed, n pushed; no other task is pushed.  A policy that
    pushes get_wood at every root decision (estimates by intention: 0.6 for get_wood, 0.3
    otherwise) records get_wood at 0.6 and each of its instances with its label."""
    from ceil_jax import scripted as Pol
    executor = Pol.oracle_executor()
    BAKE = N("bake_pork")

    def fixed(params, key, conv, legal):
        u, gate = executor(params, key, conv, legal)
        return u, gate, jnp.full(u.shape, 0.25)

    ev = _evaluate(fixed)
    assert ev.rate == 1.0 and ev.main_estimate == 0.25
    cal = ev.calibration
    np.testing.assert_allclose(cal[:, BAKE], [0.25 * 32, 32, 32])
    assert cal[2].sum() == 32
    np.testing.assert_array_equal(ev.reliability[:, 2], [32, 32])  # 0.25 falls in the third tenth
    assert ev.reliability.sum() == 64

    def pusher(params, key, conv, legal):
        u, gate = executor(params, key, conv, legal)
        top = jnp.take_along_axis(conv.stack_task, (conv.depth - 1)[:, None], 1)[:, 0]
        u = jnp.where(conv.depth == 1, GET_WOOD, u).astype(jnp.int32)
        return u, gate, jnp.where(top == GET_WOOD, 0.6, 0.3)

    ev = _evaluate(pusher)
    cal = ev.calibration
    assert ev.rate == 0.0 and ev.main_estimate == np.float32(0.3)
    assert cal[2, GET_WOOD] >= 32  # at least one instance a layout, each with its estimate
    np.testing.assert_allclose(cal[0, GET_WOOD], 0.6 * cal[2, GET_WOOD], rtol=1e-5)
    assert 0 < cal[1, GET_WOOD] <= cal[2, GET_WOOD]  # the completed ones labelled 1 (the last may be cut)
    np.testing.assert_allclose(cal[:, BAKE], [0.3 * 32, 0, 32], rtol=1e-6)  # never completed
    np.testing.assert_array_equal(ev.reliability[:, 6], cal[1:, GET_WOOD][::-1])  # get_wood's 0.6: its tenth
    np.testing.assert_array_equal(ev.reliability[:, 3], [32, 0])
    # a policy without an estimate measures no calibration
    ev = _evaluate(executor)
    assert np.isnan(ev.main_estimate) and ev.calibration[2].sum() == 0


def test_a_tie_the_expert_breaks_otherwise_is_a_mistake_only_under_the_teachers_judge():
    """hindsight_judge: from (3, 3) the tree at (1, 1) is 4 steps away by UP or LEFT first; a* is
    UP (the tie-break).  A greedy LEFT is rejected by the teacher: under 'teacher' (SPEC 7c as
    written) it taints get_wood and make_stick, under 'shortest' it does not; a greedy DOWN (away
    from the tree) taints them under both."""
    from ceil_jax import teachers as TE
    w = world(PORK_OBJECTS, (3, 3), task="make_stick")
    j = TE.judge(w, jnp.int32(GET_WOOD), jnp.int32(0), jnp.int32(0))
    on = np.flatnonzero(np.asarray(j.on_path)).tolist()
    assert int(j.a_star) == R.UP and on == [UP, PRIM0 + R.LEFT]
    assert np.flatnonzero(np.asarray(j.accept)).tolist() == [UP]
    for judge, greedy, clean in (("teacher", PRIM0 + R.LEFT, False), ("shortest", PRIM0 + R.LEFT, True),
                                 ("teacher", PRIM0 + R.DOWN, False), ("shortest", PRIM0 + R.DOWN, False)):
        proto, step = _stepper(hindsight_judge=judge)
        s = state(proto, stack([w]))
        for i, (u, g) in enumerate(((GET_WOOD, GET_WOOD), (greedy, greedy))):
            s, _ = step(s, jnp.asarray([u], jnp.int32), jnp.asarray([False]), jax.random.PRNGKey(i), VALUES, None,
                        jnp.asarray([g], jnp.int32))
        assert np.asarray(s.conv.clean[0, :2]).tolist() == [clean, clean], (judge, greedy)


def test_the_outcome_judge_lets_what_followed_judge_a_greedy_decision_applied_as_taken():
    """hindsight_judge='outcome': at beta 0 the learner's greedy UP under get_wood (into the wall,
    rejected: a* is PICKUP) is applied, the learner then picks the wood and pops get_wood
    satisfied: its own policy completed the instance, label 1; the teacher's judge (SPEC 7c as
    written) gives 0 for the same conversation, and the old rule no label at all."""
    script = [(GET_WOOD, GET_WOOD, False), (UP, UP, False), (PICKUP, PICKUP, False), (DONE, DONE, False)]
    for judge, label in (("outcome", 1.0), ("shortest", 0.0), ("teacher", 0.0)):
        ems = _run(script, hindsight_judge=judge, beta=0.0)
        assert ems[1].instructive[0] == 1 and ems[1].accepted[0] == 0, judge
        assert _labels(ems) == [(3, 1, GET_WOOD, label)], judge
        assert _outcomes(ems) == []
    # at beta 1 the teacher's answer (PICKUP) replaces the rejected UP: the decision was not
    # applied as taken, so it is judged as 'shortest' judges it (UP is on no shortest path): 0
    ems = _run([(GET_WOOD, GET_WOOD, False), (UP, UP, False), (DONE, DONE, False)], hindsight_judge="outcome")
    assert _labels(ems) == [(2, 1, GET_WOOD, 0.0)]


def test_the_outcome_judge_judges_an_explored_decision_by_its_greedy_alternative():
    """Under 'outcome' a decision drawn by exploration is judged by the greedy decision it
    replaced: greedy PICKUP (accepted) explored past by UP keeps get_wood clean (1); greedy UP
    (rejected) explored past by PICKUP taints it (0) although the instance completed; an
    instance the learner's own decisions did not complete (the decision cap cuts it) gives 0."""
    base = dict(hindsight_judge="outcome", beta=0.0)
    ems = _run([(GET_WOOD, GET_WOOD, False), (UP, PICKUP, False), (PICKUP, PICKUP, False), (DONE, DONE, False)],
               **base)
    assert _labels(ems) == [(3, 1, GET_WOOD, 1.0)]
    ems = _run([(GET_WOOD, GET_WOOD, False), (PICKUP, UP, False), (DONE, DONE, False)], **base)
    assert _labels(ems) == [(2, 1, GET_WOOD, 0.0)]
    ems = _run([(GET_WOOD, GET_WOOD, False), (UP, UP, False), (UP, UP, False)], decision_cap=3, **base)
    assert _labels(ems) == [(2, 0, MAKE_STICK, 0.0), (2, 1, GET_WOOD, 0.0)]


def test_in_the_learners_own_episodes_its_decisions_are_applied_and_judged_by_the_outcome():
    """own_episodes (beta 0 in a fraction of the episodes): at own_episodes 1 and beta 1 the
    rejected greedy UP is applied as the learner took it (not replaced by the teacher's PICKUP),
    the learner then picks the wood itself, and the 'outcome' judge labels get_wood 1; the
    teacher's judge, on the same conversation, 0."""
    script = [(GET_WOOD, GET_WOOD, False), (UP, UP, False), (PICKUP, PICKUP, False), (DONE, DONE, False)]
    for judge, label in (("outcome", 1.0), ("teacher", 0.0)):
        ems = _run(script, hindsight_judge=judge, own_episodes=1.0)
        assert ems[1].instructive[0] == 1 and ems[1].accepted[0] == 0  # still asked, still wrong
        assert ems[2].accepted[0] == 1  # PICKUP came from the learner: UP was applied, not replaced
        assert _labels(ems) == [(3, 1, GET_WOOD, label)], judge


def test_with_own_episodes_the_outcome_judge_labels_only_them():
    """At a rate so small that no layout's hash falls under it, no episode is the learner's own:
    under 'outcome' no hindsight label is written (only the own episodes' labels are unbiased),
    under 'teacher' the labels are written as before; [do]'s outcomes are labels either way."""
    script = [(GET_WOOD, GET_WOOD, False), (DO, DO, True), (PICKUP, PICKUP, False), (DONE, DONE, False)]
    assert _labels(_run(script, hindsight_judge="outcome", own_episodes=1e-9)) == []
    assert _labels(_run(script, hindsight_judge="teacher", own_episodes=1e-9)) == [(3, 1, GET_WOOD, 1.0)]
    assert _outcomes(_run(script, hindsight_judge="outcome", own_episodes=1e-9)) == [(3, GET_WOOD, 1.0)]


def test_own_episodes_are_chosen_at_their_rate_by_the_start_layout():
    """Over 4,000 fresh training layouts the share of own episodes is the rate (within 4 standard
    errors), the choice is a function of the layout alone, and rates 0 and 1 take none / all."""
    from ceil_jax import world as W
    cfg = Config(algo="ceil", task="make_stick", n_worlds=1)
    proto = P.make(cfg)
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    convs = jax.vmap(proto.new_conversation)(jax.vmap(W.reset, in_axes=(0, None, None))(keys, cfg.task_id,
                                                                                        cfg.layout_params))
    base = P.Setup(algo=proto.algo, teacher="top_down", main=cfg.task_id, t_star=proto.t_star, episode_cap=1,
                   decision_cap=1, exec_caps=proto.exec_caps, rho_floor=0.01, task_levels=None)
    for rate in (0.1, 0.25, 0.5):
        own = np.asarray(jax.vmap(lambda c, r=rate: P.own_episode(base._replace(own_episodes=r), c))(convs))
        assert abs(own.mean() - rate) < 4 * np.sqrt(rate * (1 - rate) / own.size), (rate, own.mean())
        again = np.asarray(jax.vmap(lambda c, r=rate: P.own_episode(base._replace(own_episodes=r), c))(convs))
        assert (own == again).all()
    for rate, share in ((0.0, 0.0), (1.0, 1.0)):
        assert np.asarray(jax.vmap(lambda c, r=rate: P.own_episode(base._replace(own_episodes=r), c))(convs)).mean() \
            == share


def test_in_the_learners_own_episodes_it_takes_its_greedy_decisions():
    """own_episodes 1: every episode is the learner's own and it does not explore there, so a
    tiny ceil run at eps_talk 1 (every talking decision a random one elsewhere) ends in exactly
    the state of the same run at eps_talk 0; without own episodes the two runs differ."""
    import jax.tree_util as tu
    from ceil_jax import driver as DR
    from train_helpers import tiny

    def final(own, eps):
        cfg = tiny(algo="ceil", own_episodes=own, hindsight_judge="outcome", eval_layouts=2, budget=64, eval_every=64)
        run = DR.Run(cfg, jax.random.PRNGKey(0), [cfg.values(eps_talk=eps, eps_exec=eps)]).run()
        return tu.tree_leaves(run.learner.replay.records)

    same = [np.array_equal(a, b) for a, b in zip(final(1.0, 1.0), final(1.0, 0.0))]
    assert all(same)
    assert not all(np.array_equal(a, b) for a, b in zip(final(0.0, 1.0), final(0.0, 0.0)))


def test_own_episodes_that_execute_are_greedy_executions_of_the_main_task_from_the_start():
    """own_mode 'execute' at own_episodes 1: every episode's first decision is [do] of the main
    task and the rest is the execution, greedy: no instructive request, one evaluative request
    per ended episode, every outcome the main task's, every utterance that [do] (level IV), and
    a run at eps_exec 1 ends in exactly the state of the run at eps_exec 0."""
    import jax.tree_util as tu
    from ceil_jax import driver as DR
    from ceil_jax import tasks as T
    from ceil_jax.replay import OUTCOME
    from ceil_jax.training import STAT_NAMES
    from train_helpers import tiny

    cfg = tiny(algo="ceil", own_episodes=1.0, own_mode="execute", hindsight_judge="outcome", eval_layouts=2,
               budget=12, eval_every=12)

    def run(eps):
        return DR.Run(cfg, jax.random.PRNGKey(0), [cfg.values(eps_talk=eps, eps_exec=eps, eps_do=eps)]).run()

    a, b = run(1.0), run(0.0)
    assert all(np.array_equal(x, y) for x, y in zip(tu.tree_leaves(a.learner.replay.records),
                                                     tu.tree_leaves(b.learner.replay.records)))
    stats = dict(zip(STAT_NAMES, a.counters["tot_stats"][0]))
    assert stats["instructive"] == 0 and stats["episodes"] >= 12
    assert stats["evaluative"] == stats["episodes"] == stats["requests"]
    recs = a.learner.replay.records
    outcome = np.asarray(recs.kind[0]) == OUTCOME
    # the [do]s' outcomes and the hindsight labels of the instances pushed inside the executions:
    # the main task and its subtasks only
    held = set(np.asarray(recs.intention[0])[outcome].tolist())
    assert T.index(cfg.task) in held and held <= _subtree(T.index(cfg.task))
    levels = sum(np.array([r[f"level_{k}"] for k in ("I", "II", "III", "IV")]) for r in a.rows)
    in_flight = int(np.asarray(a.learner.proto.conv.executing[0]).sum())  # started, not ended at the budget
    assert levels[:3].sum() == 0 and levels[3] == stats["episodes"] + in_flight


def _subtree(task: int) -> set:
    """The task and every task below it in the subtask trees."""
    from ceil_jax import tasks as T
    out = {task}
    for child in T.CHILDREN[task]:
        if child >= 0:
            out |= _subtree(int(child))
    return out

