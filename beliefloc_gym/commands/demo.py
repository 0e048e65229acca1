"""``beliefloc demo``: a short GridLidarLoc-v0 episode rendered to PNG frames.

The robot is kidnapped to a new pose each step (the paper's setting) unless
``--motion random_walk``; the frames show the map, the robot with its heading, the
LiDAR returns and, from the second frame on, the belief the chosen localizer answered
for the previous scan.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from ..atomic import atomic_write
from ..checks import check_int
from ..progress import progress_bar

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", default="paper-10x10", help="built-in name or map file (default: paper-10x10)")
    p.add_argument("--steps", type=int, default=8, help="number of env steps (default: 8)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    p.add_argument("--motion", default="teleport", choices=["teleport", "random_walk"])
    p.add_argument("--localizer", default="uniform", metavar="SPEC",
                   help="localizer spec as for evaluate -l: NAME, NAME[key=value,...] or module:Class[...] "
                        "(default: uniform)")
    p.add_argument("--out", default="beliefloc_demo", help="output folder (default: ./beliefloc_demo); its frames of an earlier demo are removed")


def run(args: argparse.Namespace) -> int:
    import gymnasium as gym
    from PIL import Image

    import beliefloc_gym  # noqa: F401  (registers the env ids)
    from ..evaluation import build_localizer

    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    check_int("--seed", args.seed, 0)   # gymnasium's own error for a negative seed is not a ValueError
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # The registered 100-step limit would cut a longer demo short without a word.
    env = gym.make("GridLidarLoc-v0", map=args.map, motion=args.motion, render_mode="rgb_array",
                   max_episode_steps=max(args.steps, 100))
    # a spec, as evaluate's -l: the errors of neural and of a bracketed name advise that syntax
    _, loc = build_localizer(args.localizer)
    obs, info = env.reset(seed=args.seed)
    base = env.unwrapped
    loc.reset(base.occupancy_map, base.lidar)
    # An earlier, longer demo's later frames would pass for this episode's (frame_*.png as one movie).
    for old in out.glob("frame_*.png"):
        if re.fullmatch(r"frame_\d{3,}\.png", old.name):
            old.unlink()
    odom = None
    errors = []
    for t in progress_bar(range(args.steps), desc="demo", unit="step"):
        _save(Image.fromarray(env.render()), out / f"frame_{t:03d}.png")
        belief = loc.update(obs["scan"], odom)
        obs, reward, terminated, truncated, info = env.step(belief)
        errors.append(info["cell_error"])
        odom = obs["odometry"] if args.motion == "random_walk" else None
        if terminated or truncated:
            break
    _save(Image.fromarray(env.render()), out / f"frame_{len(errors):03d}.png")
    env.close()
    print(f"{len(errors) + 1} frames written to {out.resolve()}")
    print(f"localizer {loc.name!r}: mean cell error {sum(errors) / len(errors):.2f} cells over {len(errors)} steps")
    return 0


def _save(img, path: Path) -> None:
    atomic_write(path, lambda f: img.save(f, format="PNG"))
