import hashlib, json, sys
import jax, numpy as np
import ceil_jax
from ceil_jax import Config
from ceil_jax.config import FIELDS
extra = json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}
TINY = dict(n_worlds=4, chunk=8, budget=400, learning_starts=64, replay_capacity=4096, eval_every=200,
            eval_layouts=4, heldout_states=16, target_every=5)
out = {}
for name, kw in {"ceil": dict(algo="ceil"), "ceil_perf_2lanes": dict(algo="ceil", teacher="performance", seeds=2), "ahil": dict(algo="ahil")}.items():
    ex = {k: v for k, v in extra.items() if k in FIELDS and not (k == "do_rule" and kw["algo"] == "ahil")}
    cfg = Config(**(TINY | kw | ex))
    res = ceil_jax.train(cfg, jax.random.PRNGKey(0), progress=None)
    run = res.run if hasattr(res, "run") else None
    learner = run.learner if run is not None else res.learner
    h = {}
    for part in ("params", "target", "opt_state"):
        for p, leaf in jax.tree_util.tree_flatten_with_path(getattr(learner, part))[0]:
            h[part + jax.tree_util.keystr(p)] = hashlib.sha256(np.asarray(leaf).tobytes()).hexdigest()[:16]
    rows = [{k: v for k, v in r.items() if k in ("requests", "eval_success", "loss_td", "loss_margin", "loss_success", "episodes", "level_IV", "executions", "exec_success")} for r in res.table]
    out[name] = {"leaves": h, "rows": hashlib.sha256(json.dumps(rows, sort_keys=True, default=str).encode()).hexdigest()[:16], "n": len(h)}
print(json.dumps(out))
