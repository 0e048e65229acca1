"""Write a localizer in ~30 lines, register it, and score it on GridLidarLoc-v0.

    python examples/custom_localizer.py

The idea (deliberately simple): near walls a scan has many returns, in open space few.
Each free cell predicts the fraction of beams that return (cast once from its centre);
the belief prefers cells whose prediction matches the observed fraction.
"""

import gymnasium as gym
import numpy as np

import beliefloc_gym  # noqa: F401  (registers GridLidarLoc-v0)
import localizers
from beliefloc_gym.lidar import GridRaycaster


class ReturnFraction(localizers.Localizer):
    name = "return-fraction"

    def __init__(self, sigma: float = 0.1) -> None:
        super().__init__()
        self.sigma = sigma  # std of the observed return fraction around the prediction

    def _reset(self, occupancy_map, spec):
        rows, cols = np.nonzero(occupancy_map.free_mask)
        centres = occupancy_map.cell_centers()[rows, cols]                 # (F, 2) metres
        poses = np.column_stack([centres, np.zeros(len(rows))])
        ranges = GridRaycaster(occupancy_map).cast_poses(poses, spec.bin_centers(), spec.max_range)
        self.predicted = np.zeros(occupancy_map.shape)
        self.predicted[rows, cols] = np.isfinite(ranges).mean(axis=1)      # heading-free
        return occupancy_map.free_mask.astype(float)                      # uniform prior

    def _update(self, scan, odometry):
        observed = np.mean(scan >= 0)
        return np.exp(-0.5 * ((self.predicted - observed) / self.sigma) ** 2)  # base class masks + normalizes


localizers.register("return-fraction", ReturnFraction, overwrite=True)

if __name__ == "__main__":
    env = gym.make("GridLidarLoc-v0")                                      # paper-10x10, one-shot poses
    for name in ("uniform", "return-fraction", "markov"):
        loc = localizers.make(name)
        obs, info = env.reset(seed=0)
        loc.reset(env.unwrapped.occupancy_map, env.unwrapped.lidar)
        errs, top1 = [], []
        for _ in range(100):                                               # one episode
            obs, reward, terminated, truncated, info = env.step(loc.update(obs["scan"]))
            errs.append(info["cell_error"])
            top1.append(info["top1"])
        print(f"{name:16s} mean cell error {np.mean(errs):.2f}  top-1 {np.mean(top1):.3f}")
