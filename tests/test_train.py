"""The learner and trainer: updates reduce the loss, the target network syncs on schedule, every
algorithm trains for a tiny budget (its loss terms and batches as SPEC 6 says), seeds differ, keys
reproduce, a sweep's per-lane Values reach its one compiled program, nothing retraces, evaluation
uses the learner's known set.  Bad configurations: tests/test_config.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ceil_jax
from ceil_jax import algorithms as A
from ceil_jax import Config
from ceil_jax import evaluation as EV
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import tasks as T
from ceil_jax import training as TR
from ceil_jax import driver as DR
from ceil_jax import learner as LR
from ceil_jax import world as W
from cli_helpers import check_outputs, run_cli
from train_helpers import tiny, trainer


def _finite_rows(rows):
    for r in rows:
        for k, v in r.items():
            if k.startswith(("loss_", "rho_")) or k in ("eval_success", "requests", "episodes", "wall_s"):
                assert np.isfinite(v) or (k.startswith("loss_") and r["updates"] == 0), (k, v)


def _compiled(tr) -> tuple:
    """How often each compiled program of the trainer's act and update was compiled: (act's
    programs ..., update); act under idle_lanes='skip' runs one program while every lane is
    active and another for a chunk with an idle lane (``act.programs``; None: not built)."""
    programs = [p for p in getattr(tr.act, "programs", (tr.act,)) if p is not None]
    return tuple(p._cache_size() for p in programs) + (tr.update._cache_size(),)


def _spy_act(tr, calls):
    """The trainer with its act recording (requests before the chunk, eps_frl) at each call."""
    def act(learner, values, eps_frl, beta, active, limit):
        calls.append((np.asarray(learner.proto.requests).copy(), np.asarray(eps_frl).copy()))
        return tr.act(learner, values, eps_frl, beta, active, limit)
    return tr._replace(act=act)


def _greedy_share(cfg, tr, run, eps):
    """One more chunk of lane 0 (from a copy of the learner) with frl rate ``eps``: the share of its
    decisions that are the greedy legal decision of the network at the recorded state."""
    learner = jax.tree.map(jnp.copy, run.learner)  # act donates its learner
    start = int(learner.replay.size[0, 0])
    learner, _ = tr.act(learner, run.values, jnp.full((1, 1), eps, jnp.float32), jnp.zeros(1), jnp.ones(1, bool),
                         jnp.full(1, 2 ** 31 - 1, jnp.int32))
    # a transition is written one micro-step late: the chunk's first records (one per world) are
    # the previous chunk's last decisions
    start += cfg.n_worlds
    r = jax.tree.map(lambda x: np.asarray(x[0, start:int(learner.replay.size[0, 0])]), learner.replay.records)
    assert len(r.decision) >= 16
    params = jax.tree.map(lambda x: x[0], learner.params)
    q, _ = N.for_config(cfg).apply({"params": params}, jax.vmap(W.planes)(r.cells, r.agent.astype(np.int32)),
                                   r.inventory, r.intention)
    greedy = np.argmax(np.where(r.legal & (np.arange(P.N_DECISIONS) != P.DO), np.asarray(q), -np.inf), axis=1)
    return float((r.decision == greedy).mean())


@pytest.mark.parametrize("algo", ["ceil", "ahil", "hil", "fil", "frl"])
def test_every_algorithm_trains_for_a_tiny_budget(algo):
    # (ceil and ahil: an outcome ring that this run fills without wrapping, so the counts below are
    # exact; the default recipe's 0.002 of the tiny replay is 8 records)
    ring = dict(replay_split=(0.5, 0.4, 0.1)) if algo in ("ceil", "ahil") else {}
    cfg = tiny(algo=algo, frl_eps_fraction=0.5, **ring)
    calls = []
    tr = trainer(cfg, 1)
    # the SPEC's eps_do (0.03, not the default preset's 0.003), so that a run this short executes
    values = cfg.values(eps_do=0.03) if algo in ("ceil", "ahil") else None
    run = DR.Run(cfg, jax.random.PRNGKey(0), values, trainer=_spy_act(tr, calls)).run()
    # programs compiled by now (the trainer may be shared with other modules' runs of this
    # configuration, tests/conftest.py): none of the checks below may add one
    compiled = _compiled(tr)
    assert run.finished() and int(run.requests()[0]) == cfg.budget  # exactly (SPEC 7b)
    assert run.counters["updates"] > 0
    rows = run.rows
    assert [r["lane"] for r in rows] == [0] * len(rows) and len(rows) >= 2
    assert rows[0]["requests"] == 0 and rows[-1]["requests"] == cfg.budget
    # exact request accounting: the rows' instructive and evaluative requests add up to the budget
    # (frl's requests are its per-step reward requests, neither kind)
    talked = sum(r["instructive_requests"] + r["evaluative_requests"] for r in rows)
    assert talked == (0 if algo == "frl" else cfg.budget)
    if algo not in ("ceil", "ahil"):
        assert all(r["evaluative_requests"] == 0 for r in rows)
    _finite_rows(rows)
    for leaf in jax.tree.leaves(run.learner.params):
        assert np.isfinite(np.asarray(leaf)).all()
    # the batches held the record kinds the algorithm writes: with executions (ceil, ahil) every
    # kind, else transitions only
    executes = algo in ("ceil", "ahil")
    for r in rows:
        if r["updates"] > 0:
            assert (r["batch_exec"] > 0 and r["batch_outcome"] > 0) if executes else \
                (r["batch_exec"] == r["batch_outcome"] == 0 and r["batch_transition"] == 1), r
    # frl's epsilon decays linearly with the requests made, from start to end over the first
    # frl_eps_fraction of the budget; each chunk acts with the value at its start
    req, eps = np.array([c[0] for c in calls]), np.array([c[1] for c in calls])
    frac = np.clip(req / (0.5 * cfg.budget), 0, 1)
    np.testing.assert_allclose(eps[:, :, 0], 1.0 + frac * (0.05 - 1.0), rtol=1e-6)
    assert ((frac > 0) & (frac < 1)).any() and (frac == 1).any()  # a decaying and a settled chunk
    if algo == "frl":
        # ... and it is frl's exploration rate: at 0 every decision is greedy on Q, at 1 most are not
        greedy_share = [_greedy_share(cfg, tr, run, eps) for eps in (0.0, 1.0)]
        assert greedy_share[0] == 1.0 and greedy_share[1] < 0.5, greedy_share
    # one more update from the final replay, with every stored execution made a success (so the
    # self-imitation weights are 1): each term the algorithm trains is positive and finite, and
    # the others are exactly zero
    rep = run.learner.replay
    # the metrics' execution counts are the outcome records written (no ring wrapped at this
    # budget), per executed intention, and their successes are those records' scores
    # (the outcome ring also holds the hindsight labels, SPEC 7c: execution id -1)
    n_stored = int(np.asarray(rep.size)[0, 2])
    assert n_stored < cfg.replay_segments[2]
    start = int(rep.start[2])
    of_do = np.asarray(rep.records.exec_id[0, start:start + n_stored]) >= 0
    n_out = int(of_do.sum())
    out_int = np.asarray(rep.records.intention[0, start:start + n_stored])[of_do]
    out_score = np.asarray(rep.records.score[0, start:start + n_stored])[of_do]
    assert (n_stored > n_out) == executes  # hindsight labels: ceil and ahil
    assert sum(r["executions"] for r in rows) == n_out
    assert (n_out > 0) == executes
    for t, name in enumerate(T.NAMES):
        assert sum(r[f"executions_{name}"] for r in rows) == int((out_int == t).sum()), name
        ok = sum(r[f"exec_success_{name}"] * r[f"executions_{name}"] for r in rows if r[f"executions_{name}"])
        assert ok == pytest.approx(float(out_score[out_int == t].sum())), name
    rep = rep.replace(outcome_score=(rep.outcome_id >= 0).astype(rep.outcome_score.dtype))
    if executes:
        assert (np.asarray(rep.size)[0, 1:] > 0).all()  # execution and outcome records are stored
    _, terms = tr.update(run.learner.replace(replay=rep), run.values, jnp.ones(1, bool))
    terms = np.asarray(terms)[0]
    assert _compiled(tr) == compiled  # these checks compiled nothing new
    for i, (name, on) in enumerate(zip(LR.LOSS_NAMES, A.ALGORITHMS[algo].terms)):
        if on:
            assert np.isfinite(terms[i]) and terms[i] > 0, (name, terms[i])
        else:
            assert terms[i] == 0.0, name
    assert np.isfinite(terms[4]) and terms[4] > 0


@pytest.mark.parametrize("algo", ["ahil", "hil", "fil", "frl"])
def test_cli_smoke_every_algorithm(algo, tmp_path):
    """experiments/run.py writes every output for each algorithm (ceil: test_cli_runs.py's
    pre-trained run).  It sits here, after the tiny-budget test, because its configuration is
    the same program: the CLI run reuses that compiled trainer instead of compiling it again."""
    out = str(tmp_path / algo)
    assert run_cli("--algo", algo, "--budget", "64", "--eval-every", "32", "--out", out) == 0
    check_outputs(out, 64)


def test_seeds_are_different_learners_and_a_key_reproduces_its_run():
    cfg = tiny(seeds=2)
    tr = trainer(cfg, 2)
    # the trainer may come compiled from another module's run of this configuration
    before = _compiled(tr)
    a = DR.Run(cfg, jax.random.PRNGKey(1), trainer=tr).run()
    b = DR.Run(cfg, jax.random.PRNGKey(1), trainer=tr).run()
    pa, pb = (jax.tree.leaves(x.learner.params) for x in (a, b))
    assert not np.allclose(np.asarray(pa[0][0]), np.asarray(pa[0][1]))  # two lanes, two learners
    for x, y in zip(pa, pb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    np.testing.assert_equal(strip(a.rows), strip(b.rows))  # NaN-aware
    # no retracing across chunks or runs: each jitted piece compiled once, here or before (act's
    # program for a chunk with an idle lane only if a lane ended before another, here or before)
    after = _compiled(tr)
    assert after[0] == after[-1] == 1 and all(m <= n <= 1 for m, n in zip(before, after)), (before, after)


@pytest.mark.parametrize("lane_map,n_costs,seeds", [
    ("unroll", 2, 1),  # the seeds test's two-lane program, compiled already
    pytest.param("vmap", 3, 2, marks=pytest.mark.slow),  # six lanes of batched weights
])
def test_sweep_costs_and_seeds_in_one_compiled_program(monkeypatch, lane_map, n_costs, seeds):
    """Several Values settings x seeds in one program; each lane's Values reach it: the costs in
    the protocol's accumulated episode costs, the learning rate in the first update."""
    # one update per chunk (driver fields: the program is the same)
    cfg = tiny(lane_map=lane_map, update_unit="micro_step", replay_ratio=0.5)
    costs = [(0.01, 0.05, 0.2), {"cost_wrong": 0.2, "cost_evaluate": 1.0, "lr": 1e-4}, (0.0, 0.05, 0.2)][:n_costs]
    lanes = n_costs * seeds
    lr = np.repeat([1e-3, 1e-4, 1e-3][:n_costs], seeds)  # the default preset's lr, where not swept
    seen, real_run, real_step = {}, DR.Run.run, DR.Run.step

    def recording_run(self, *args, **kw):
        seen["initial"] = jax.tree.map(np.array, self.learner.params)  # a copy: updates donate the buffers
        return real_run(self, *args, **kw)

    def recording_step(self):
        real_step(self)
        if "first_update" not in seen and (np.asarray(self.learner.updates) == 1).all():
            seen["first_update"] = jax.tree.map(np.array, self.learner.params)

    monkeypatch.setattr(DR.Run, "run", recording_run)
    monkeypatch.setattr(DR.Run, "step", recording_step)
    res = ceil_jax.sweep(cfg, costs=costs, seeds=seeds, key=jax.random.PRNGKey(2))
    assert res.run.trainer is TR.make_train(cfg.replace(budget=7, target_every=9), lanes)  # shared program
    assert res.eval_success.shape[:2] == (n_costs, seeds) and res.requests.shape == res.eval_success.shape
    assert res.run.lanes == lanes
    act_all, *act_some, update = _compiled(res.run.trainer)
    assert act_all == update == 1 and all(n <= 1 for n in act_some)
    rows = res.table
    assert {(r["cost_index"], r["seed"]) for r in rows} == {(c, s) for c in range(n_costs) for s in range(seeds)}
    assert {r["cost_evaluate"] for r in rows if r["cost_index"] == 1} == {1.0}
    first = [r["cost_correct"] for r in rows if r["cost_index"] == 0]
    assert first and all(c == pytest.approx(0.01) for c in first)
    assert n_costs < 3 or {r["cost_correct"] for r in rows if r["cost_index"] == 2} == {0.0}
    assert res.final_success.shape == (n_costs, seeds)
    # lane = cost * seeds + seed: seed s starts from the same network under every cost setting
    for leaf in jax.tree.leaves(seen["initial"]):
        leaf = np.asarray(leaf)
        for s in range(seeds):
            for c in range(1, n_costs):
                np.testing.assert_array_equal(leaf[s], leaf[c * seeds + s])
    if seeds > 1:
        kernel = np.asarray(seen["initial"]["Dense_0"]["kernel"])
        assert not np.array_equal(kernel[0], kernel[1])  # the two seeds differ
    # the costs: every request a lane made (ended and running episodes) was priced with its own
    # Values, and the counts tell the settings apart in every lane
    tot, running = res.run.counters["tot_stats"], np.asarray(res.run.learner.proto.conv.cost).sum(1)
    col = {n: tot[:, TR.STAT_NAMES.index(n)] for n in ("episode_cost", "instructive", "accepted", "evaluative")}
    paid = col["episode_cost"] + running

    def price(c):  # [lanes] the cost of each lane's requests at setting c
        cc, cw, ce = (float(getattr(res.run.values, f)[seeds * c])
                      for f in ("cost_correct", "cost_wrong", "cost_evaluate"))
        return cc * col["accepted"] + cw * (col["instructive"] - col["accepted"]) + ce * col["evaluative"]

    prices = np.stack([price(c) for c in range(n_costs)])  # [setting, lane]
    np.testing.assert_allclose(paid, prices[np.arange(lanes) // seeds, np.arange(lanes)], rtol=1e-4)
    for lane in range(lanes):
        assert len(np.unique(np.round(prices[:, lane], 3))) == n_costs, prices[:, lane]
    # the learning rate: Adam's first step moves every parameter with a non-zero gradient by
    # lr * g / (|g| + eps), that is by lr itself for all but vanishing gradients
    for before, after in zip(jax.tree.leaves(seen["initial"]), jax.tree.leaves(seen["first_update"])):
        for lane in range(lanes):
            step = np.abs(after[lane] - before[lane]).ravel()
            step = step[step > 0]
            if step.size > 10:
                assert np.median(step) / lr[lane] == pytest.approx(1.0, rel=0.02), (lane, np.median(step))


def _fixed_batch_learner(algo, lanes=1):
    """A learner whose replay is cut down to its first 16 records (one batch) from real episodes."""
    cfg = tiny(algo=algo, learning_starts=10**9)
    tr = trainer(cfg, lanes)
    run = DR.Run(cfg, jax.random.PRNGKey(3), trainer=tr)
    run.step()  # acting only (learning_starts is never reached)
    assert int(RB.total(run.learner.replay)[0]) >= 16
    rep = run.learner.replay  # at most 16 records of each kind, the first ones written
    run.learner = run.learner.replace(replay=rep.replace(size=jnp.minimum(rep.size, 16)))
    return cfg, tr, run


@pytest.mark.parametrize("algo", ["ceil", "hil"])
def test_updates_on_a_fixed_batch_reduce_the_loss(algo):
    cfg, tr, run = _fixed_batch_learner(algo)
    active = jnp.ones(1, bool)
    learner, values = run.learner, run.values
    first = None
    losses = []
    for _ in range(30):
        learner, terms = tr.update(learner, values.replace(lr=jnp.full(1, 1e-3, jnp.float32)), active)
        losses.append(float(terms[0, LR.LOSS_NAMES.index("total")]))
    first, last = np.mean(losses[:3]), np.mean(losses[-3:])
    assert last < 0.5 * first, losses



def test_sweep_refuses_non_finite_costs_before_compiling():
    with pytest.raises(ValueError, match="must be finite"):
        ceil_jax.sweep(tiny(), costs=[(0.01, float("nan"), 0.2)], seeds=1)


def test_kernel_init_reaches_the_network():
    """Config.kernel_init picks the initialiser: the 1024 -> 256 kernel starts with std
    1/sqrt(1024) under lecun_normal (the default) and sqrt(2/1024) under he_normal."""
    for name, std in (("lecun_normal", 1 / 32), ("he_normal", 2 ** 0.5 / 32)):
        cfg = tiny(algo="hil", kernel_init=name)
        tr = TR.make_train(cfg)
        learner = tr.init(DR.Run.lane_keys(jax.random.PRNGKey(0), cfg.seeds))
        kernel = np.asarray(learner.params["Dense_0"]["kernel"])
        assert kernel.shape[-2:] == (1024, 256)
        assert abs(kernel.std() / std - 1) < 0.02, (name, kernel.std())



def test_training_keys_and_layouts_are_disjoint_from_evaluation():
    """Lane keys come from the training stream: no lane key is the eval stream's key, and no
    layout a learner trains on (its first worlds, its reset bank and the banks that replace it
    between chunks) equals an evaluation layout (this config's, nor the default 100)."""
    cfg = tiny(seeds=2)  # the seeds test's program
    key = jax.random.PRNGKey(0)
    keys = np.asarray(DR.Run.lane_keys(key, 2))
    eval_stream = np.asarray(W.stream(key, "eval"))
    assert not any(np.array_equal(k, eval_stream) for k in keys)
    run = DR.Run(cfg, key, trainer=trainer(cfg, 2))
    ev_keys = jnp.concatenate([EV.eval_keys(cfg.eval_seed, n) for n in (cfg.eval_layouts, Config().eval_layouts)])
    ev = jax.jit(jax.vmap(W.reset, in_axes=(0, None, None)), static_argnums=1)(ev_keys, cfg.task_id, cfg.layout_params)
    ev_maps = {(np.asarray(c).tobytes(), tuple(np.asarray(a))) for c, a in zip(ev.cells, ev.agent)}
    ps = run.learner.proto
    grab = lambda x: np.array(x)  # noqa: E731  (act donates the learner's buffers)
    train = [(grab(ps.conv.world.cells), grab(ps.conv.world.agent)), (grab(ps.bank.cells), grab(ps.bank.agent))]
    for _ in range(3):
        run.step()
        train.append((grab(run.learner.proto.bank.cells), grab(run.learner.proto.bank.agent)))
    seen = set()
    for cells, agent in train:
        for c, a in zip(np.asarray(cells).reshape(-1, 10, 10), np.asarray(agent).reshape(-1, 2)):
            assert (c.tobytes(), tuple(a)) not in ev_maps
            seen.add((c.tobytes(), tuple(a)))
    bank = cfg.bank_size or 4 * cfg.n_worlds
    assert len(seen) > 0.9 * 2 * (cfg.n_worlds + 4 * bank)  # fresh layouts, not one bank again



def test_evaluation_uses_the_learners_known_set(monkeypatch):
    """Trainer.evaluate runs each lane with its own known set: a learner that does not know a task
    cannot push it in evaluation.  The network's greedy policy is replaced by one that pushes
    get_iron whenever it may (outside bake_pork's tree: pushed over and over, the main task is
    never done) and otherwise follows the expert (which solves every layout)."""
    from types import SimpleNamespace

    from ceil_jax import scripted as POL
    from ceil_jax import tasks as T

    expert, get_iron = POL.oracle_executor(), T.index("get_iron")

    def pusher(pv, key, conv, legal):
        u, gate = expert(None, key, conv, legal)
        return jnp.where(legal[:, get_iron], get_iron, u).astype(jnp.int32), gate

    real = EV.make_evaluator
    monkeypatch.setattr(EV, "make_evaluator", lambda proto, policy, n, **kw: real(proto, pusher, n, **kw))
    monkeypatch.setattr(TR, "_evaluation", TR._evaluation.__wrapped__)  # a fresh evaluator, not a shared one
    cfg = tiny(eval_layouts=8)
    tr = TR._build.__wrapped__(TR.program_config(cfg), 2)  # a fresh build, with the replaced policy
    known = np.zeros((2, T.N_TASKS), bool)
    known[:, [T.index(k) for k in cfg.known_tasks]] = True
    assert known[0, get_iron]  # the default known set holds get_iron
    known[1, get_iron] = False
    learner = SimpleNamespace(params={"unused": jnp.zeros((2, 1))}, proto=SimpleNamespace(known=jnp.asarray(known)))
    values = TR.stack_values([cfg.values()] * 2)
    assert tr.evaluate(learner, values, 0)[0] == 0.0
    assert tr.evaluate(learner, values, 1)[0] == 1.0


def test_exec_noops_drop_leaves_out_the_self_imitation_of_decisions_that_change_nothing():
    """One update of a tiny ceil from a replay that holds only the EXEC records of one satisfied
    execution (score 1): moves into the wall (they change nothing) or moves onto floor.  With
    exec_noops='imitate' (SPEC 6) the self-imitation margin of the wall moves is positive; with
    'drop' it is exactly 0, while that of the floor moves is the same under both."""
    from ceil_jax import rules as R
    up, down = P.PRIM0 + R.ACTIONS.index("UP"), P.PRIM0 + R.ACTIONS.index("DOWN")
    n = 8
    cells = np.zeros((n, R.SIZE, R.SIZE), np.uint8)
    cells[:, 0, :] = cells[:, -1, :] = cells[:, :, 0] = cells[:, :, -1] = R.BLOCK
    legal = np.zeros((n, P.N_DECISIONS), bool)
    legal[:, P.PRIM0:P.DO] = True
    key = jax.random.PRNGKey(0)
    si = LR.LOSS_NAMES.index("self_imitation")
    got = {}
    for mode in ("imitate", "drop"):
        cfg = tiny(algo="ceil", exec_noops=mode)
        tr = trainer(cfg, 1)
        run = DR.Run(cfg, key, trainer=tr)
        for name, decision in (("wall", up), ("floor", down)):
            recs = RB._zeros(n).replace(kind=jnp.full(n, RB.EXEC, jnp.uint8), cells=jnp.asarray(cells),
                                        agent=jnp.ones((n, 2), jnp.uint8), intention=jnp.full(n, T.index("get_wood")),
                                        legal=jnp.asarray(legal), decision=jnp.full(n, decision, jnp.int32),
                                        exec_id=jnp.full(n, 3, jnp.int32))
            rep = jax.vmap(lambda rb: RB.insert(rb, recs, jnp.asarray([3]), jnp.asarray([1.0]), jnp.asarray([True])))(
                run.learner.replay)
            learner = jax.tree.map(jnp.copy, run.learner)  # (update donates its learner)
            _, terms = tr.update(learner.replace(replay=rep), run.values, jnp.ones(1, bool))
            got[mode, name] = float(np.asarray(terms)[0, si])
    assert got["imitate", "wall"] > 0 and got["drop", "wall"] == 0.0, got
    assert got["imitate", "floor"] > 0 and np.isclose(got["drop", "floor"], got["imitate", "floor"], rtol=1e-6), got


def test_train_says_what_it_does_unless_told_not_to(capsys):
    """ceil_jax.train and sweep printed nothing for minutes: by default they print their stages and
    the command line's progress line on stderr; progress=False keeps them silent."""
    cfg = tiny()
    DR.train(cfg, jax.random.PRNGKey(0))
    err = capsys.readouterr().err
    stages = ["building the protocol and the trainer", "evaluating on 4 unseen layouts", "compiling the acting chunk",
              "requests 96 / 96 "]
    at = [err.find(s) for s in stages]
    assert all(i >= 0 for i in at) and at == sorted(at), err
    DR.train(cfg, jax.random.PRNGKey(0), progress=False)
    assert capsys.readouterr().err == ""


def test_a_sweep_that_has_made_no_difference_yet_says_so_and_why(capsys):
    """The README's sweep (cost_evaluate 0.2 against 1.0) was identical in every column at a
    budget that runs in minutes, and nothing said why: cost_evaluate enters only through [do]
    decisions, none of which were taken.  Here [do] is never taken (eps_do 0, tau 1), and sweep's
    last line says so."""
    cfg = tiny(lane_map="unroll", update_unit="micro_step", replay_ratio=0.5)  # the sweep test's program
    never = cfg.values(eps_do=0.0, tau=1.0)
    res = ceil_jax.sweep(cfg, costs=[(0.01, 0.05, 0.2), (0.01, 0.05, 1.0)], seeds=1, key=jax.random.PRNGKey(2),
                         values=never)
    err = capsys.readouterr().err
    assert not any(r["evaluative_requests"] for r in res.table) and res.run.counters["updates"] > 0
    strip = lambda ci: [{k: v for k, v in r.items() if k not in ("lane", "wall_s", "cost_index", "cost_evaluate")}  # noqa: E731
                        for r in res.table if r["cost_index"] == ci]
    assert len(strip(0)) == len(strip(1)) >= 3
    for a, b in zip(strip(0), strip(1)):  # alike to float32 rounding (the two lanes' own arithmetic)
        assert a == pytest.approx(b, rel=1e-5, abs=1e-7, nan_ok=True)
    note = err.strip().splitlines()[-1]
    assert note.startswith("note: the 2 cost settings have made no difference yet") and \
        "cost_evaluate enters only through the [do] decisions" in note and "evaluative_requests 0" in note, err
