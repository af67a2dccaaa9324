"""The interaction protocol (SPEC 4-6) against independent expectations:

3. a random legal policy never breaks the protocol's bookkeeping invariants, for every algorithm
   (requests, costs, the stack and caps, per-episode accounting, records, execution ids, levels,
   the known set and rho, each re-derived here from what each step saw and did; the episode ids
   and discounted returns the transitions carry, and the return from each decision on that the
   replay derives from them, against sums over the emitted rewards);
micro_step compiling once: test_no_retrace.py; silent execution's one request per episode and the evaluator's regression test: test_protocol.py;
the teachers' answers and rho: test_teachers.py; SPEC 7b: test_protocol_signals.py; bad
configurations: test_config.py.
"""
from __future__ import annotations

import types

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ceil_jax import oracle as O
from ceil_jax import scripted as POL
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import tasks as T
from ceil_jax.config import Config

from hand_built import fresh_state as _fresh_state

N = T.index
PRIM0, DO, DONE, ND = P.PRIM0, P.DO, P.DONE, P.N_DECISIONS
GET_COAL, MAKE_STONE_PICKAXE, BAKE_PORK = N("get_coal"), N("make_stone_pickaxe"), N("bake_pork")


# --- 3. a random legal policy never breaks an invariant ------------------------------------------

CHUNK = 600
CHUNK_VALUES = (Config(preset="paper").values(), Config(preset="paper").values(cost_correct=0.02, cost_wrong=0.07, cost_evaluate=0.3))


def _mixed(expert, p_expert):
    """The random legal policy, replaced by ``expert`` with probability ``p_expert`` where the
    expert's decision is legal (so episodes also succeed)."""
    rnd = POL.random_policy()

    def policy(params, key, conv, legal):
        k_r, k_e, k_mix = jax.random.split(key, 3)
        u, gate = rnd(params, k_r, conv, legal)
        u_e, _ = expert(params, k_e, conv, legal)
        ok = jnp.take_along_axis(legal, u_e[:, None], 1)[:, 0] & (u_e != DO)
        use = ok & (jax.random.uniform(k_mix, u.shape) < p_expert)
        return jnp.where(use, u_e, u), gate

    return policy


def _driver(proto, policy):
    """A jitted chunk of CHUNK micro-steps (rollout's loop, plus what each step saw and did)."""

    def step(s, key, values):
        k_pol, k_step = jax.random.split(key)
        pre = proto.legal(s)
        u, gate = policy(None, k_pol, s.conv, pre)
        c = s.conv
        top = jnp.take_along_axis(c.stack_task, (c.depth - 1)[:, None], 1)[:, 0]
        base = jnp.take_along_axis(c.stack_base, (c.depth - 1)[:, None], 1)[:, 0]
        chain, length, a_star, sat = jax.vmap(O.valid_chain)(c.world, top, base)  # the oracle's view
        seen = dict(u=u, gate=gate, legal=pre & ((jnp.arange(ND) != DO)[None, :] | gate[:, None]), top=top,
                    executing=c.executing, depth=c.depth, exec_depth=c.exec_depth, agent=c.world.agent, inventory=c.world.inventory,
                    chain=chain, length=length, a_star=a_star, sat=sat)
        s2, em = proto.micro_step(s, u, gate, k_step, values)
        c2 = s2.conv
        after = dict(depth=c2.depth, steps=c2.world.steps, decisions=c2.decisions, conv_requests=c2.requests,
                     requests=s2.requests, episodes=s2.episodes, known=s2.known, rho=s2.rho,
                     next_exec_id=s2.next_exec_id)
        return s2, (em, seen, after)

    def chunk(s, key, values):
        return jax.lax.scan(lambda c, k: step(c, k, values), s, jax.random.split(key, CHUNK))

    return jax.jit(chex.assert_max_traces(chunk, n=1))


# bank_size = n_worlds: one compiled layout bank for every case (the bank wraps; layouts repeat)
_W = dict(n_worlds=128, bank_size=128)
RANDOM_CASES = {  # (config, policy, whether some episodes must succeed)
    # ceil keeps the rules of before SPEC 7b (rho from every pop, levels by stack depth); the
    # others the default ones (rho from executions, levels by tree distance).  No episode is the
    # learner's own (own_episodes 0; the default recipe's tenth are greedy executions whose
    # decisions are not the policy's: tests/test_hindsight.py checks them)
    "ceil": (Config(algo="ceil", teacher="language", beta=0.0, episode_cap=60, exec_cap=15, rho_rule="pops",
                    level_rule="depth", own_episodes=0.0, **_W), POL.random_policy(), False),
    "ahil": (Config(algo="ahil", teacher="performance", beta=1.0, episode_cap=60, own_episodes=0.0, **_W),
             _mixed(POL.oracle_talker(), 0.5), False),
    "hil": (Config(algo="hil", teacher="top_down", beta=0.0, **_W), POL.random_policy(), False),  # default caps
    "fil": (Config(algo="fil", teacher="language", beta=1.0, episode_cap=100, **_W),
            _mixed(POL.oracle_talker(teacher_tasks=False), 0.5), True),
    "frl": (Config(algo="frl", teacher="top_down", beta=0.0, **_W), _mixed(POL.oracle_executor(), 0.9), True),
}


def _cat(trees):
    return jax.tree.map(lambda *x: np.concatenate(x, 0), *trees)


def _trace(name):
    """Three chunks of the random policy of RANDOM_CASES[name], and what each step saw and did."""
    cfg, policy, must_succeed = RANDOM_CASES[name]
    proto = P.make(cfg)
    algo = proto.algo
    chex.clear_trace_counter()
    run = _driver(proto, policy)
    s = _fresh_state(proto, jax.random.PRNGKey(7))
    outs, cost_vals = [], []
    for i, values in enumerate(CHUNK_VALUES):  # new key, state and Values: no retrace
        s, out = run(s, jax.random.PRNGKey(1000 + i), values)
        outs.append(jax.device_get(out))
        cost_vals.append(np.broadcast_to(np.array([float(values.cost_correct), float(values.cost_wrong),
                                                   float(values.cost_evaluate)]), (CHUNK, 3)))
    final = jax.device_get(s)
    em, seen, after = _cat(outs)
    cv = np.concatenate(cost_vals, 0)  # [L, 3] the Values of each step
    L, B = seen["u"].shape
    t_idx = np.arange(L)[:, None]
    u, legal, exe = seen["u"], seen["legal"], seen["executing"]
    assert np.all(legal[np.arange(L)[:, None], np.arange(B)[None, :], u]), "the policy chose an illegal decision"
    talking = ~exe
    silent = algo.silent
    hier = not silent

    per_step = em.instructive + em.evaluative + em.rewards  # [L, B]
    ep = em.episode
    return types.SimpleNamespace(**{k: v for k, v in locals().items() if k in TRACE_NAMES})


TRACE_NAMES = ("proto", "algo", "run", "s", "final", "cv", "t_idx", "talking", "silent", "hier", "cfg", "policy", "must_succeed", "outs", "cost_vals", "i", "values", "em", "seen", "after", "L", "B", "u", "legal", "exe", "out", "per_step", "ep")


def _check_requests_and_costs(t):
    """Request totals and per-step costs."""
    final, cv, talking, silent, em, after, u, per_step = (t.final, t.cv, t.talking, t.silent, t.em, t.after, t.u, t.per_step)
    # -- request totals
    per_step = em.instructive + em.evaluative + em.rewards  # [L, B]
    assert np.all(np.isin(em.instructive, [0, 1])) and np.all(np.isin(em.evaluative, [0, 1]))
    assert np.all(np.isin(em.rewards, [0, 1]))
    np.testing.assert_array_equal(after["requests"], np.cumsum(per_step.sum(1)))
    assert np.all(np.diff(after["requests"]) >= 0)
    assert final.requests == after["requests"][-1]
    np.testing.assert_array_equal(after["episodes"], np.cumsum(em.episode.valid.sum(1)))
    if silent:
        assert np.all(em.instructive == 0) and np.all(em.evaluative == 0)
        np.testing.assert_array_equal(em.rewards, (u >= PRIM0) & (u < DO))
        assert np.all(em.rewards == 1)  # frl: every decision is a primitive with one reward request
    else:
        assert np.all(em.rewards == 0)
        np.testing.assert_array_equal(em.instructive, talking & (u != DO))
        np.testing.assert_array_equal(em.evaluative, em.outcome.valid)

    # -- per-step cost: instructive cost (correct or wrong) + evaluative cost
    instr_cost = em.cost - em.evaluative * cv[:, 2:3]
    is_c = np.isclose(instr_cost, cv[:, 0:1], atol=1e-6)
    is_w = np.isclose(instr_cost, cv[:, 1:2], atol=1e-6)
    assert np.all(np.where(em.instructive == 1, is_c | is_w, np.isclose(instr_cost, 0.0, atol=1e-6)))
    assert np.all(np.isfinite(em.cost))



def _check_stack_and_episodes(t):
    """The stack, the caps and per-episode accounting."""
    proto, algo, cv, silent, cfg, must_succeed, em, after, L, B, u, per_step, ep = (t.proto, t.algo, t.cv, t.silent, t.cfg, t.must_succeed, t.em, t.after, t.L, t.B, t.u, t.per_step, t.ep)
    # -- the stack and the caps (after each step, ended episodes restarted)
    assert after["depth"].min() >= 1 and after["depth"].max() <= P.DEPTH
    assert after["steps"].max() <= proto.episode_cap and after["decisions"].max() <= proto.decision_cap
    if algo.talk[: T.N_TASKS].any():
        assert after["depth"].max() == P.DEPTH, "the random walk never filled the stack (weak test)"
    ep = em.episode
    assert ep.valid.any(), "no episode ended (weak test)"
    assert np.all(ep.steps[ep.valid] <= proto.episode_cap) and np.all(ep.steps[ep.valid] >= 0)
    assert np.all(np.isfinite(ep.cost[ep.valid])) and np.all(ep.cost[ep.valid] >= 0)
    np.testing.assert_array_equal(after["decisions"][ep.valid], 0)
    np.testing.assert_array_equal(after["steps"][ep.valid], 0)
    np.testing.assert_array_equal(after["depth"][ep.valid], 1)
    np.testing.assert_array_equal(after["conv_requests"][ep.valid], 0)

    # -- per-episode accounting from the per-step counts
    is_prim = (u >= PRIM0) & (u < DO)
    n_checked = 0
    for b in range(B):
        ends = np.flatnonzero(ep.valid[:, b])
        starts = np.concatenate([[0], ends[:-1] + 1])
        for a, e in zip(starts, ends):
            seg = slice(a, e + 1)
            assert e + 1 - a <= proto.decision_cap  # one decision per micro-step
            assert ep.requests[e, b] == per_step[seg, b].sum()
            assert ep.cost[e, b] == pytest.approx(em.cost[seg, b].sum(), abs=1e-4)
            ne = em.evaluative[seg, b].sum()
            c_eval = (cv[seg, 2] * em.evaluative[seg, b]).sum()
            cmin = (np.minimum(cv[seg, 0], cv[seg, 1]) * em.instructive[seg, b]).sum() + c_eval
            cmax = (np.maximum(cv[seg, 0], cv[seg, 1]) * em.instructive[seg, b]).sum() + c_eval
            assert cmin - 1e-4 <= ep.cost[e, b] <= cmax + 1e-4
            assert ne == em.outcome.valid[seg, b].sum()
            if cfg.beta == 0.0:
                assert ep.steps[e, b] == is_prim[seg, b].sum()
            if silent:
                assert ep.requests[e, b] == ep.steps[e, b] and ep.cost[e, b] == 0.0
            # running conversation counters within the episode
            np.testing.assert_array_equal(after["conv_requests"][a:e, b], np.cumsum(per_step[a:e, b]))
            n_checked += 1
        if len(ends) == 0 or ends[-1] < L - 1:
            a = 0 if len(ends) == 0 else ends[-1] + 1
            np.testing.assert_array_equal(after["conv_requests"][a:, b], np.cumsum(per_step[a:, b]))
            np.testing.assert_array_equal(after["decisions"][a:, b], np.arange(1, L - a + 1))
    assert n_checked == ep.valid.sum()
    if must_succeed:
        assert ep.success[ep.valid].any(), "no episode succeeded (weak test)"



def _check_transitions(t):
    """Transitions: one per talking decision, emitted at the next talking state."""
    algo, final, cv, t_idx, talking, silent, hier, cfg, em, seen, after, B, u, legal, exe, ep = (t.algo, t.final, t.cv, t.t_idx, t.talking, t.silent, t.hier, t.cfg, t.em, t.seen, t.after, t.B, t.u, t.legal, t.exe, t.ep)
    # -- transitions: one per talking decision, emitted at the next talking state
    tr = em.transition
    v = tr.valid
    assert not v[0].any()
    makes = (talking | silent) & np.ones_like(u, bool)  # every decision of the random policy is legal
    last = np.maximum.accumulate(np.where(makes, t_idx, -1), axis=0)
    maker = np.concatenate([np.full((1, B), -1), last[:-1]], 0)  # the last pending-maker before t
    tt, bb = np.nonzero(v)
    m = maker[tt, bb]
    assert np.all(m >= 0)
    np.testing.assert_array_equal(tr.decision[tt, bb], u[m, bb])
    np.testing.assert_array_equal(tr.intention[tt, bb], seen["top"][m, bb])
    np.testing.assert_array_equal(tr.legal[tt, bb], legal[m, bb])
    np.testing.assert_array_equal(tr.obs.agent[tt, bb], seen["agent"][m, bb])
    np.testing.assert_array_equal(tr.obs.inventory[tt, bb], seen["inventory"][m, bb])
    np.testing.assert_array_equal(tr.next_legal[tt, bb], legal[tt, bb])  # [do] where the gate opened
    np.testing.assert_array_equal(tr.next_intention[tt, bb], seen["top"][tt, bb])
    np.testing.assert_array_equal(tr.next_obs.agent[tt, bb], seen["agent"][tt, bb])
    assert np.all(tr.legal[tt, bb, tr.decision[tt, bb]]), "a transition's decision is outside its legal mask"
    if not algo.gated:
        assert not tr.legal[..., DO][v].any() and not tr.next_legal[..., DO][v].any()
    assert np.all(~exe[tt, bb] | silent)  # resolved at a talking state
    if hier:
        assert np.all(~exe[m, bb])
    ep_cum = np.cumsum(ep.valid, 0)
    ended_between = ep_cum[tt - 1, bb] - np.where(m > 0, ep_cum[np.maximum(m - 1, 0), bb], 0) > 0
    np.testing.assert_array_equal(tr.terminal[tt, bb], ended_between)
    assert np.all(np.isfinite(tr.reward[v]))
    d_, r_, lab, hl = tr.decision[tt, bb], tr.reward[tt, bb], tr.label[tt, bb], tr.has_label[tt, bb]
    cvm = cv[m]
    if silent:
        assert not hl.any() and np.all(np.isin(r_, [0.0, 1.0]))
        assert np.all(tr.terminal[tt, bb][r_ == 1.0])
        # one +1 per succeeded episode (the last ones may still be pending)
        pend = final.conv.pending
        still = (pend.valid & pend.terminal & (pend.reward == 1.0)).sum()
        assert (r_ == 1.0).sum() + still == ep.success[ep.valid].sum()
    else:
        np.testing.assert_array_equal(hl, d_ != DO)
        np.testing.assert_allclose(r_[d_ == DO], -cvm[d_ == DO, 2], rtol=1e-6)
        right = hl & (lab == d_)
        np.testing.assert_allclose(r_[right], -cvm[right, 0], rtol=1e-6)
        np.testing.assert_allclose(r_[hl & ~right], -cvm[hl & ~right, 1], rtol=1e-6)
        assert np.all((lab[hl] >= 0) & (lab[hl] < ND) & (lab[hl] != DO))
        if not algo.teacher_tasks:
            assert np.all(lab[hl] >= PRIM0)
        # the teacher against the oracle at the decision's state (SPEC 4 step 3, SPEC 5)
        ch, ln, ap, sat = seen["chain"][m, bb], seen["length"][m, bb], PRIM0 + seen["a_star"][m, bb], seen["sat"][m, bb]
        in_chain = np.any(ch == d_[:, None], axis=1)
        correct = np.where(sat, d_ == DONE, in_chain | (d_ == ap))
        np.testing.assert_array_equal((lab == d_)[hl], correct[hl])
        wrong = hl & ~correct
        depth_at = np.concatenate([np.ones((1, B), int), after["depth"][:-1]], 0)[m, bb]
        # tasks are candidates only where the learner could push them (not on a full stack)
        use_chain = algo.teacher_tasks & (ln > 0) & (depth_at < P.DEPTH)
        in_c = np.where(use_chain, np.any(ch == lab[:, None], axis=1), lab == ap)
        if cfg.teacher == "top_down":
            expect = np.where(sat, DONE, np.where(use_chain, ch[:, 0], ap))
            np.testing.assert_array_equal(lab[wrong], expect[wrong])
        elif cfg.teacher == "performance":
            assert np.all(np.where(sat, lab == DONE, in_c)[wrong])
        else:  # language: C plus a*
            assert np.all(np.where(sat, lab == DONE, in_c | (lab == ap))[wrong])
        assert wrong.any() and (hl & correct).any(), "weak test: no wrong or no correct decisions"
        # what was applied: the learner's decision, or with beta=1.0 the answer to a wrong one
        applied = np.where(wrong & (cfg.beta == 1.0), lab, d_)
        depth_before = np.concatenate([np.ones((1, B), int), after["depth"][:-1]], 0)[m, bb]
        steps_before = np.concatenate([np.zeros((1, B), int), after["steps"][:-1]], 0)[m, bb]
        go_on = hl & ~ep.valid[m, bb]
        pushed = go_on & (applied < T.N_TASKS) & (depth_before < P.DEPTH)
        np.testing.assert_array_equal(seen["top"][tt, bb][pushed], applied[pushed])
        np.testing.assert_array_equal(after["depth"][m, bb][pushed], depth_before[pushed] + 1)
        stepped = go_on & (applied >= PRIM0) & (applied < DO)
        np.testing.assert_array_equal(after["steps"][m, bb][stepped], steps_before[stepped] + 1)
        popped = go_on & (applied == DONE)
        np.testing.assert_array_equal(after["depth"][m, bb][popped], depth_before[popped] - 1)
    # every decision that made a pending transition is emitted once, unless still pending
    pend = final.conv.pending
    np.testing.assert_array_equal(v.sum(0), makes.sum(0) - pend.valid)
    np.testing.assert_array_equal(tr.terminal.sum(0) + (pend.valid & pend.terminal), ep.valid.sum(0))



def _check_executions(t):
    """Execution records, ids and outcomes."""
    algo, final, t_idx, talking, silent, em, seen, after, L, B, u, legal, exe, out = (t.algo, t.final, t.t_idx, t.talking, t.silent, t.em, t.seen, t.after, t.L, t.B, t.u, t.legal, t.exe, t.out)
    # -- execution records, ids and outcomes
    ex, out = em.exec, em.outcome
    if silent:
        assert not ex.valid.any() and not out.valid.any()
    else:
        np.testing.assert_array_equal(ex.valid, exe)
        et, eb = np.nonzero(ex.valid)
        np.testing.assert_array_equal(ex.decision[et, eb], u[et, eb])
        np.testing.assert_array_equal(ex.legal[et, eb], legal[et, eb])
        assert np.all(ex.legal[et, eb, ex.decision[et, eb]]) and not np.any(ex.decision[et, eb] == DO)
        assert not ex.legal[..., DO][ex.valid].any()
        np.testing.assert_array_equal(ex.obs.agent[et, eb], seen["agent"][et, eb])
        starts = talking & (u == DO)
        if algo.gated:
            assert starts.any(), "no execution started (weak test)"
            assert out.valid.any()
        else:
            assert not starts.any()
        # ids are handed out in (step, world) order
        st_t, st_b = np.nonzero(starts)
        ids = np.full((L, B), -1)
        ids[st_t, st_b] = np.arange(len(st_t))
        assert final.next_exec_id == len(st_t)
        np.testing.assert_array_equal(after["next_exec_id"], np.cumsum(starts.sum(1)))
        latest = np.maximum.accumulate(ids, axis=0)  # the id of each world's latest execution
        np.testing.assert_array_equal(ex.exec_id[et, eb], latest[et, eb])
        ot, ob = np.nonzero(out.valid)
        np.testing.assert_array_equal(out.exec_id[ot, ob], latest[ot, ob])
        assert len(np.unique(out.exec_id[ot, ob])) == len(ot), "an execution ended twice"
        assert np.all(np.isin(out.score[ot, ob], [0.0, 1.0]))
        # every started execution ended, or is still running
        assert len(ot) + final.conv.executing.sum() == len(st_t)
        start_step = np.maximum.accumulate(np.where(starts, t_idx, -1), axis=0)[ot, ob]
        np.testing.assert_array_equal(out.intention[ot, ob], seen["top"][start_step, ob])
        np.testing.assert_array_equal(out.obs.agent[ot, ob], seen["agent"][start_step, ob])
        # an exec record of an execution comes before its outcome, in the same world
        out_step = np.full(len(st_t), L)
        out_step[out.exec_id[ot, ob]] = ot
        assert np.all(et <= out_step[ex.exec_id[et, eb]])
        np.testing.assert_array_equal(st_b[ex.exec_id[et, eb]], eb)



def _check_levels_known_rho(t):
    """Utterance levels, the known set and rho."""
    algo, talking, silent, hier, cfg, em, seen, after, L, B, u, out = (t.algo, t.talking, t.silent, t.hier, t.cfg, t.em, t.seen, t.after, t.L, t.B, t.u, t.out)
    # -- utterance levels, the known set and rho
    lv = em.levels
    assert np.all(np.isin(lv, [0, 1]))
    if silent:
        assert not lv.any()
    else:
        if cfg.level_rule == "depth":  # [do] acts at its depth index d-1, a push lands on index d
            at = np.where(u == DO, seen["depth"] - 1, np.where(u < T.N_TASKS, seen["depth"], 3))
            level = 3 - np.minimum(at, 3)
        else:  # SPEC 7b: the uttered task's level in the bake_pork tree, written out by hand
            by_hand = np.zeros(T.N_TASKS, int)
            by_hand[[BAKE_PORK, GET_COAL, N("hit_pig"), MAKE_STONE_PICKAXE, N("make_arrow"), N("make_bow")]] = \
                [3, 2, 2, 1, 1, 1]
            level = np.where(u == DO, by_hand[seen["top"]], np.where(u < T.N_TASKS, by_hand[np.minimum(u, 18)], 0))
        expect = np.zeros((L, B, 4), bool)
        expect[np.arange(L)[:, None], np.arange(B)[None, :], level] = True
        expect &= (talking & (u != DONE))[..., None]
        np.testing.assert_array_equal(lv.astype(bool), expect)
        if not algo.gated and cfg.level_rule == "depth":
            assert not lv[..., 3].any()  # never level IV without [do]
        if not algo.gated and cfg.level_rule == "tree":  # IV without [do]: a push of the main task
            np.testing.assert_array_equal(lv[..., 3].astype(bool), talking & (u == BAKE_PORK))
    assert np.all(np.diff(after["known"].astype(int), axis=0) >= 0)
    assert np.all(np.isfinite(after["rho"])) and after["rho"].min() >= 0 and after["rho"].max() <= 1
    if hier and cfg.rho_rule == "pops":
        assert after["rho"][-1].max() > 0  # something was popped
    elif cfg.rho_rule == "executions":
        # rho replayed from the outcomes: each ended execution of task k moves rho_k toward its
        # score, a cap that cut it (it did not end with the [done] of its own instance) a failure
        out = em.outcome
        own_done = (u == DONE) & (seen["depth"] == seen["exec_depth"])
        won = (out.score > 0) & own_done
        ref = np.zeros(T.N_TASKS)
        for t in range(L):
            for k in range(T.N_TASKS):
                ended = out.valid[t] & (out.intention[t] == k)
                n = ended.sum()
                if n:
                    keep = 0.99 ** n
                    ref[k] = keep * ref[k] + (1 - keep) * (won[t] & ended).sum() / n
            np.testing.assert_allclose(after["rho"][t], ref, atol=1e-5)
        if algo.gated:
            assert out.valid.any() and (won & out.valid).any(), "no execution ended, or none won (weak test)"
        else:  # a learner that never executes keeps rho = 0 (its performance teacher is uniform)
            assert not out.valid.any()
            np.testing.assert_array_equal(after["rho"], 0.0)


def _check_episode_returns(t, worlds=16):
    """Episode ids (the first B episodes 0..B-1, then each new one the next in world order), each
    transition's discounted return before it and gamma^t, and ``replay.returns`` (the return from
    a decision to its episode's end, NaN while the episode runs), against sums over the emitted
    rewards of the first ``worlds`` worlds; for a talking learner the undiscounted return of an
    episode is minus its cost (every cost is one transition's reward)."""
    em, B, L, cv, talking, silent, u = t.em, t.B, t.L, t.cv, t.talking, t.silent, t.u
    tr, ep = em.transition, em.episode
    gamma = float(CHUNK_VALUES[0].gamma)
    assert all(float(v.gamma) == gamma for v in CHUNK_VALUES)
    makes = (talking | silent) & np.ones_like(u, bool)
    last = np.maximum.accumulate(np.where(makes, t.t_idx, -1), axis=0)
    maker = np.concatenate([np.full((1, B), -1), last[:-1]], 0)
    # the id of each world's k-th episode, independently of the code's counter
    ends_t, ends_b = np.nonzero(ep.valid)  # row-major: time, then world order
    ids = {(b, 0): b for b in range(B)}
    count = np.zeros(B, int)
    for j, (te, b) in enumerate(zip(ends_t, ends_b)):
        count[b] += 1
        ids[(b, count[b])] = B + j
    per_episode = {}  # (world, k) -> [(reward, return_before, discount, emitted at, made at)]
    for b in range(worlds):
        for tt in np.flatnonzero(tr.valid[:, b]):
            m = maker[tt, b]
            k = int(ep.valid[:m, b].sum())  # episodes of world b ended before the decision at m
            assert tr.episode_id[tt, b] == ids[(b, k)]
            per_episode.setdefault((b, k), []).append((tr.reward[tt, b], tr.return_before[tt, b], tr.discount[tt, b], tt, m))
    n_ended = n_costed = 0
    for (b, k), rows in per_episode.items():
        r = np.array([x[0] for x in rows], np.float64)
        disc = gamma ** np.arange(len(r))
        np.testing.assert_allclose([x[2] for x in rows], disc, rtol=1e-5)
        np.testing.assert_allclose([x[1] for x in rows], np.concatenate([[0], np.cumsum(disc * r)[:-1]]), atol=1e-5)
        ended = k < int(ep.valid[:, b].sum())
        n_ended += ended
        if ended and not silent and tr.terminal[rows[-1][3], b]:  # its last transition emitted
            e = np.flatnonzero(ep.valid[:, b])[k]
            if np.all(cv[rows[0][4]] == cv[e]):  # the episode within one chunk's costs (piecewise constant)
                assert -r.sum() == pytest.approx(ep.cost[e, b], abs=1e-4)
                n_costed += 1
    assert n_ended > worlds and (silent or n_costed > worlds), "few ended episodes (weak test)"
    # the replay's return from each decision on
    sub = jax.tree.map(lambda x: x[:, :worlds], em)
    rb = RB.insert_emission(RB.init((int(tr.valid[:, :worlds].sum()) + 1, 1, 1)), sub)
    recs = jax.tree.map(lambda x: x[: int(tr.valid[:, :worlds].sum())], rb.records)
    got = np.asarray(RB.returns(rb, recs))
    expect = {}
    for (b, k), rows in per_episode.items():
        r = np.array([x[0] for x in rows], np.float64)
        ended = k < int(ep.valid[:, b].sum()) and any(tr.terminal[x[3], b] for x in rows)
        for i, x in enumerate(rows):
            togo = np.sum(r[i:] * gamma ** np.arange(len(r) - i)) if ended else np.nan
            expect[(ids[(b, k)], i)] = togo
    order = np.asarray(recs.episode_id)
    seen_i = {}
    want = []
    for e_id in order:
        i = seen_i.get(int(e_id), 0)
        seen_i[int(e_id)] = i + 1
        want.append(expect[(int(e_id), i)])
    np.testing.assert_allclose(got, want, atol=2e-4, rtol=1e-4)
    assert np.isfinite(got).sum() > 0 and np.isnan(got).sum() > 0


@pytest.mark.parametrize("name", list(RANDOM_CASES))
def test_random_legal_policy_keeps_every_invariant(name):
    t = _trace(name)
    _check_requests_and_costs(t)
    _check_stack_and_episodes(t)
    _check_transitions(t)
    _check_executions(t)
    _check_levels_known_rho(t)
    _check_episode_returns(t)
