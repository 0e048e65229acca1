"""The paper's Table 1 in a page: localizers scored along one trajectory of paper-10x10.

    python examples/reproduce_table1.py [--steps 150] [--seed 2024]

The paper drives a robot through its 10 x 10 map (10 m cells, 10 m LiDAR range, 720 bins)
and reports the mean cell error (eq. 5) of its Markov baseline (5.20) and its network
(5.37). Here the same setting is one seeded ``random_walk`` episode, and every localizer
answers each scan on its own (one-shot, as in the paper). ``beliefloc reproduce --quick``
runs this and four more tables, with figures, into a report.
"""

import argparse

from beliefloc_gym.evaluation import markdown_table, run_all, summaries, trajectory_episode

PAPER = {"Markov (paper's baseline)": 5.20, "NN (paper's network)": 5.37}
LOCALIZERS = [
    "uniform",                          # the floor: ignores the scan
    "markov[mode=paper]",               # the report's appendix, exactly (8 headings, 8 sections)
    "markov[mode=beam]",                # per-beam model, 48 headings, sub-cell lattice
    "neural",                           # the shipped paper-10x10 checkpoint
]

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150, help="scans along the trajectory")
    parser.add_argument("--seed", type=int, default=2024, help="seed of the trajectory")
    args = parser.parse_args()

    # 1. One random-walk trajectory in the paper's configuration: scans, true poses, odometry.
    episode = trajectory_episode("paper-10x10", n=args.steps, seed=args.seed)
    # 2. Every localizer sees the same scans; each belief is scored against the true cell.
    runs = run_all(LOCALIZERS, episode, progress=False)
    # 3. The table: mean cell error (eq. 5), top-1, log-likelihood of the true cell, speed.
    print(f"paper-10x10, {args.steps} scans of one trajectory (seed {args.seed}), one-shot:\n")
    print(markdown_table(summaries(runs)))
    print("\nreported in the paper: " + ", ".join(f"{k} {v:.2f}" for k, v in PAPER.items()))
