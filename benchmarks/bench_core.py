"""Simulator-core performance (issue 2): ray casting and env stepping.

    python benchmarks/bench_core.py [--quick]

Prints absolute figures and, because these machines are noisy, ratios against baselines
measured in the same run: the pymunk raycaster for ray casting, and the same env with the
pymunk raycaster for stepping. Targets: grid raycaster >= 10 M rays/s on one core and >= 50x
pymunk; GridLidarLoc-v0 on paper-50x50 (teleport, grid) >= 5,000 steps/s.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # one core, as the target says

import gymnasium as gym
import numpy as np

import beliefloc_gym  # noqa: F401
from beliefloc_gym import LidarSpec, builtin_map
from beliefloc_gym.lidar import GridRaycaster, PymunkRaycaster
from beliefloc_gym.world import World
from _timing import best_time as _best


def bench_rays(map_name: str, n_poses: int, repeats: int) -> dict[str, float]:
    m = builtin_map(map_name)
    world = World(m, 0.2 * m.cell_size)
    rng = np.random.default_rng(0)
    poses = np.array([world.sample_pose(rng) for _ in range(n_poses)])
    rel = LidarSpec().ray_angles()
    grid = GridRaycaster(m)
    pm = PymunkRaycaster(world.space, world.lidar_filter)
    grid.cast_poses(poses[:2], rel, 10.0)  # compile
    n_rays = n_poses * rel.size
    t_batch = _best(lambda: grid.cast_poses(poses, rel, 10.0), repeats)
    ca, sa = np.cos(rel), np.sin(rel)
    t_scan = _best(lambda: [grid.cast_fan(x, y, th, ca, sa, 10.0) for x, y, th in poses], repeats)
    # pymunk on the same poses: a subset of them hit walls in another share of rays, and the
    # ratio then compared two workloads (56x vs 42x on two subsets of 10 poses, review)
    t_pm = _best(lambda: [pm.cast_fan(x, y, th, ca, sa, 10.0) for x, y, th in poses], max(3, repeats // 2))
    a = grid.cast_poses(poses, rel, 10.0)
    b = np.array([pm.cast_fan(x, y, th, ca, sa, 10.0) for x, y, th in poses])
    with np.errstate(invalid="ignore"):     # inf - inf: both missed, counted by the first term
        same = (np.isinf(a) & np.isinf(b)) | (np.abs(a - b) <= 1e-6)
    return {"grid_batch": n_rays / t_batch, "grid_per_scan": n_rays / t_scan,
            "pymunk": n_rays / t_pm, "differing": int((~same).sum()), "rays": int(a.size)}


def bench_env(map_name: str, raycaster: str, motion: str, n_steps: int) -> float:
    env = gym.make("GridLidarLoc-v0", map=map_name, raycaster=raycaster, motion=motion,
                   max_episode_steps=10**9)
    env.reset(seed=0)
    belief = np.ones(env.unwrapped.occupancy_map.shape, np.float32)
    for _ in range(20):
        env.step(belief)
    t = time.perf_counter()
    for _ in range(n_steps):
        env.step(belief)
    return n_steps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    reps = 2 if args.quick else 5
    steps = 1000 if args.quick else 5000

    print("== ray casting (720 rays per pose, one core) ==")
    for name in ("paper-10x10", "paper-50x50"):
        r = bench_rays(name, 200 if args.quick else 1000, reps)
        print(f"{name:12s} grid batch {r['grid_batch'] / 1e6:7.1f} M rays/s | grid per-scan "
              f"{r['grid_per_scan'] / 1e6:6.1f} M rays/s | pymunk {r['pymunk'] / 1e6:6.3f} M rays/s | "
              f"speed-up grid/pymunk {r['grid_batch'] / r['pymunk']:6.0f}x (per-scan "
              f"{r['grid_per_scan'] / r['pymunk']:5.0f}x; target >= 50x) | rays differing by > 1e-6 m: "
              f"{r['differing']} of {r['rays']:,}")

    print("== GridLidarLoc-v0 step() calls per second (one process, gym.make wrappers) ==")
    for name in ("paper-10x10", "paper-50x50"):
        for motion in ("teleport", "random_walk"):
            g = bench_env(name, "grid", motion, steps)
            p = bench_env(name, "pymunk", motion, max(100, steps // 10))
            print(f"{name:12s} {motion:11s} grid {g:8.0f} steps/s | pymunk {p:6.0f} steps/s | "
                  f"ratio {g / p:5.1f}x")


if __name__ == "__main__":
    main()
