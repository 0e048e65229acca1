"""Quickstart: kidnap a robot on the paper's map and score a localizer's beliefs.

    python examples/quickstart.py
"""

import gymnasium as gym

import beliefloc_gym  # noqa: F401  (registers GridLidarLoc-v0)
import localizers

env = gym.make("GridLidarLoc-v0")                       # paper-10x10, 720-bin LiDAR, 10 m range
loc = localizers.make("uniform")                        # or "markov", "neural", your own
obs, info = env.reset(seed=0)
loc.reset(env.unwrapped.occupancy_map, env.unwrapped.lidar)
errors = []
for _ in range(50):
    belief = loc.update(obs["scan"])                    # one-shot: this scan only
    obs, reward, terminated, truncated, info = env.step(belief)
    errors.append(info["cell_error"])
print(f"{loc.name}: mean cell error {sum(errors) / len(errors):.2f} cells over {len(errors)} poses")
