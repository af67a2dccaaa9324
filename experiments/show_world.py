"""Render a random Mining layout of a main task and the top-down expert's solution.

Prints the initial text view, the expert's actions by name, the final view and whether the expert
succeeded; writes a PNG of the initial state (--out) and a filmstrip of the solution (--film).

    python experiments/show_world.py --task smelt_silver --seed 3 --layout shifted
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import jax
import numpy as np

from ceil_jax import oracle, render, rules, tasks, world


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--task", default="bake_pork", choices=tasks.MAIN_TASKS, help="main task of the layout")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the layout")
    p.add_argument("--layout", default="train", choices=world.DISTRIBUTIONS,
                   help="layout distribution (eval draws its keys from the disjoint eval stream)")
    p.add_argument("--max-steps", type=int, default=300, help="length of the expert rollout (scan)")
    p.add_argument("--out", default="world.png", help="PNG of the initial state")
    p.add_argument("--film", default="film.png", help="filmstrip PNG of the solution ('' to skip)")
    p.add_argument("--every", type=int, default=0,
                   help="filmstrip keeps every k-th state (0: choose k for about 16 frames)")
    p.add_argument("--cols", type=int, default=8, help="filmstrip frames per row")
    p.add_argument("--cell-px", type=int, default=24, help="pixels per grid cell")
    args = p.parse_args(argv)
    if args.max_steps < 1:
        p.error("--max-steps must be >= 1")
    if args.every < 0:
        p.error("--every must be >= 0")
    if args.cols < 1:
        p.error("--cols must be >= 1")
    if args.cell_px < 4:
        p.error("--cell-px must be >= 4")
    return args


def describe_actions(initial, actions, states) -> list[str]:
    """Action names, interactions tagged with the object acted on and '!' when nothing happened."""
    out, prev = [], initial
    for a, s in zip(actions, states):
        if a < 0:
            break
        name = rules.ACTIONS[a]
        if a >= rules.PICKUP:
            r, c = (int(v) for v in prev.agent)
            changed = not np.array_equal(prev.inventory, s.inventory)
            name += f"[{render.cell_name(prev.cells, r, c)}]" + ("" if changed else "!")
        out.append(name)
        prev = s
    return out


def main(argv=None) -> int:
    args = parse_args(argv)
    t0 = time.time()
    task = tasks.index(args.task)
    key = world.stream(jax.random.PRNGKey(args.seed), "eval" if args.layout == "eval" else "train")
    state = world.reset(key, task, world.layout_params(args.layout))
    actions, states = jax.jit(oracle.expert_trajectory, static_argnums=1)(state, args.max_steps)
    actions = np.asarray(actions)
    frames = render.unstack(states)
    initial = render.unstack(state)[0]

    n = int((actions >= 0).sum())
    final = frames[n - 1] if n else initial
    ok = bool(np.asarray(world.success(final)))

    print(f"task {args.task}, layout {args.layout}, seed {args.seed}")
    print(render.ascii(initial))
    print()
    names = describe_actions(initial, actions, frames)
    print(f"expert actions ({n}; [x] = object acted on):")
    for i in range(0, len(names), 10):
        print(f"  {i + 1:3d}: " + " ".join(names[i:i + 10]))
    print()
    print(render.ascii(final))
    print()
    if ok:
        print(f"expert succeeded in {n} steps")
    else:
        print(f"expert did NOT finish {args.task} within --max-steps {args.max_steps} "
              f"(it took all {n}); rerun with a larger --max-steps", file=sys.stderr)
        print(f"expert failed: not done after {n} steps")

    render.save_png(args.out, initial, cell_px=args.cell_px)
    print(f"wrote {args.out} (initial state)")
    if args.film:
        every = args.every or max(1, math.ceil(n / 15))
        picks = list(range(every - 1, n, every))
        if n and picks[-1] != n - 1:
            picks.append(n - 1)
        film = [initial] + [frames[i] for i in picks]
        render.save_png(args.film, film, cell_px=args.cell_px, ncols=args.cols)
        print(f"wrote {args.film} ({len(film)} frames: start, then every {every}th state and the last)")
    print(f"({time.time() - t0:.1f} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
