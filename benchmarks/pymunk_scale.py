"""Where the pymunk caster stops agreeing with the grid caster: one generated map (20 x 24
cells) at cell sizes 1 m to 1e-6 m, 200 random poses x 360 rays each, counting the rays that
differ by more than 1e-6 cell. Chipmunk's segment queries miss walls at the smallest scale.

    python benchmarks/pymunk_scale.py
"""
import numpy as np
from beliefloc_gym import OccupancyMap, generate_map, LidarSpec
from beliefloc_gym.world import World
from beliefloc_gym.lidar import GridRaycaster, PymunkRaycaster
g = generate_map("clutter", seed=1, shape=(20, 24), density=0.3).grid
rel = LidarSpec(bins=360).ray_angles()
for s in (1.0, 1e-2, 1e-4, 1e-6):
    m = OccupancyMap(g, cell_size=s)
    w = World(m, 0.2 * s)
    rng = np.random.default_rng(0)
    P = np.array([w.sample_pose(rng) for _ in range(200)])
    a = GridRaycaster(m).cast_poses(P, rel, 30 * s)
    b = PymunkRaycaster(w.space, w.lidar_filter).cast_poses(P, rel, 30 * s)
    with np.errstate(invalid="ignore"):
        bad = ~((np.isinf(a) & np.isinf(b)) | (np.abs(a - b) <= 1e-6 * s))
    far = np.nanmax(np.where(bad & np.isfinite(a) & np.isfinite(b), np.abs(a - b) / s, 0)) if bad.any() else 0
    print(f"cell {s:g} m: {bad.sum()} of {a.size} rays differ by > 1e-6 cell (largest finite gap {far:.2f} cells)")
