"""The pixel baseline of the generalisation suite: Fitted-Q Iteration with scikit-learn's
Extra-Trees on 16×16 RGB thumbnails of a visual gridworld's views.

It learns on exactly the task vcp learns on: `vcp render JOB --views -o DIR` writes every cell's
view, where each move leads and the moves that start a shortest path (DIR/views.json), and this
script reads nothing else. Interactions are uniformly random moves (or, with `--exploration
balanced`, the move tried fewest times from the cell, ties at random, as vcp's `exploration =
"balanced"`) in episodes of at most `--episode-steps` steps from a uniformly drawn non-goal cell
(exploring starts), as vcp's learners collect theirs. Prints one JSON line: cells whose greedy move starts a shortest path,
success from the start cells, interactions, seconds.

    python pixel_fqi.py DIR --seed 1 [--interactions 1000] [--discount 0.9] [--iterations 100]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image
from sklearn.ensemble import ExtraTreesRegressor

THUMBNAIL = 16


def thumbnails(directory, cells):
    """One row per state: the view shrunk to 16×16 by area averaging, RGB in [0, 1]."""
    rows = []
    for cell in cells:
        with Image.open(directory / cell["view"]) as view:
            small = view.convert("RGB").resize((THUMBNAIL, THUMBNAIL), Image.Resampling.BOX)
        rows.append(np.asarray(small, dtype=np.float32).reshape(-1) / 255.0)
    return np.stack(rows)


def collect(task, n, episode_steps, rng, balanced=False):
    """`n` random interactions as (state, action, reward, next state, terminal) arrays."""
    cells = task["cells"]
    starts = [c["state"] for c in cells if not c["goal"]]
    n_actions = len(task["actions"])
    tries = np.zeros((len(cells), n_actions), dtype=np.int64)
    batch = []
    while len(batch) < n:
        state = starts[rng.integers(len(starts))]
        for _ in range(episode_steps):
            if balanced:
                least = np.flatnonzero(tries[state] == tries[state].min())
                action = int(least[rng.integers(len(least))])
            else:
                action = int(rng.integers(n_actions))
            tries[state, action] += 1
            moved = int(rng.integers(n_actions)) if rng.random() < task["slip"] else action
            following = cells[state]["next"][moved]
            goal = cells[following]["goal"]
            reward = task["goal_reward"] if goal else task["step_reward"]
            batch.append((state, action, reward, following, goal))
            if goal or len(batch) == n:
                break
            state = following
    s, a, r, s2, done = (np.array(column) for column in zip(*batch))
    return s, a, r.astype(np.float64), s2, done.astype(bool)


def fitted_q(x, batch, n_actions, discount, iterations, seed, trees):
    """Q-values of every state after at most `iterations` Extra-Trees backups (one forest per
    action), and the backups made. Each action's forest keeps its random state from one backup
    to the next, so once the targets stop changing the forests do too, and iteration stops."""
    s, a, r, s2, done = batch
    q = np.zeros((len(x), n_actions))
    for iteration in range(iterations):
        target = r + discount * np.where(done, 0.0, q[s2].max(axis=1))
        new_q = np.zeros_like(q)
        for action in range(n_actions):
            rows = a == action
            if not rows.any():
                continue
            forest = ExtraTreesRegressor(
                n_estimators=trees,
                min_samples_split=2,
                max_features=1.0,
                n_jobs=1,
                random_state=seed * n_actions + action,
            )
            forest.fit(x[s[rows]], target[rows])
            new_q[:, action] = forest.predict(x)
        converged = np.array_equal(new_q, q)
        q = new_q
        if converged:
            return q, iteration + 1
    return q, iterations


def evaluate(task, greedy, episodes, max_steps, rng):
    """Cells whose greedy move is optimal (of the non-goal cells), and success from the starts."""
    cells = task["cells"]
    judged = [c for c in cells if not c["goal"]]
    optimal = sum(1 for c in judged if int(greedy[c["state"]]) in c["optimal_actions"])
    starts = [c["state"] for c in cells if c["start"]]
    n_actions = len(task["actions"])
    successes = 0
    for _ in range(episodes):
        state = starts[rng.integers(len(starts))]
        for _ in range(max_steps):
            action = int(greedy[state])
            if rng.random() < task["slip"]:
                action = int(rng.integers(n_actions))
            state = cells[state]["next"][action]
            if cells[state]["goal"]:
                successes += 1
                break
    return optimal, len(judged), successes / episodes


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("views", type=Path, help="a `vcp render --views` output directory")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--interactions", type=int, default=1000)
    parser.add_argument("--episode-steps", type=int, default=20)
    parser.add_argument("--exploration", choices=["uniform", "balanced"], default="uniform")
    parser.add_argument("--discount", type=float, default=0.9)
    parser.add_argument("--iterations", type=int, default=100, help="most backups")
    parser.add_argument("--trees", type=int, default=50)
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    parser.add_argument("--max-steps", type=int, default=100, help="evaluation step cap")
    args = parser.parse_args()

    table = args.views / "views.json"
    try:
        task = json.loads(table.read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"{table}: not a `vcp render --views` table: {e}")
    if task.get("task") != "visual-gridworld":
        sys.exit(f"{table}: a visual-gridworld table is needed, this one is {task.get('task')!r}")

    started = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    x = thumbnails(args.views, task["cells"])
    batch = collect(task, args.interactions, args.episode_steps, rng,
                    balanced=args.exploration == "balanced")
    n_actions = len(task["actions"])
    q, backups = fitted_q(x, batch, n_actions, args.discount, args.iterations, args.seed, args.trees)
    learning_seconds = time.perf_counter() - started
    optimal, judged, success = evaluate(
        task, q.argmax(axis=1), args.episodes, args.max_steps, np.random.default_rng(args.seed + 1)
    )
    print(
        json.dumps(
            {
                "cells_with_optimal_action": [optimal, judged],
                "success_rate": success,
                "interactions": len(batch[0]),
                "backups": backups,
                "learning_seconds": round(learning_seconds, 2),
            }
        )
    )


if __name__ == "__main__":
    main()
