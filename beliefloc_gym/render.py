"""Rendering an env state to an RGB frame: map, belief heatmap, robot and LiDAR returns.

Frames are drawn with Pillow (fast, no figure machinery); ``human`` mode shows them in a
matplotlib window. Image row 0 is the *top* of the map (highest y).
"""

from __future__ import annotations

import math

import numpy as np

from .maps.occupancy import OccupancyMap

__all__ = ["Renderer"]

_FREE = np.array([245, 245, 245], np.float64)
_WALL = np.array([45, 45, 55], np.uint8)


def _heat(v: np.ndarray) -> np.ndarray:
    """Map [0, 1] to a white -> yellow -> orange -> red ramp (reads well on a white map and
    keeps the dark-grey walls distinct even where the belief peaks)."""
    stops = np.array([[245, 245, 245], [254, 224, 139], [253, 141, 60], [215, 48, 39]], np.float64)
    x = np.clip(v, 0.0, 1.0) * (len(stops) - 1)
    i = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - i)[..., None]
    return stops[i] * (1 - f) + stops[i + 1] * f


class Renderer:
    """Draws frames for one map at ``pixels_per_cell`` (default: ~480 px on the long side, and
    at least 2 per cell: wider on maps of more than 240 cells a side)."""

    def __init__(self, occupancy_map: OccupancyMap, pixels_per_cell: int | None = None) -> None:
        self.map = occupancy_map
        h, w = occupancy_map.shape
        self.ppc = pixels_per_cell or max(2, 480 // max(h, w))
        self.size = (w * self.ppc, h * self.ppc)
        self._fig = None

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """World (x, y) metres -> image (u, v) pixels."""
        x0, y0 = self.map.origin
        h = self.map.shape[0]
        k = self.ppc / self.map.cell_size
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([(xy[..., 0] - x0) * k, h * self.ppc - (xy[..., 1] - y0) * k], -1)

    def frame(self, pose: tuple[float, float, float], robot_radius: float,
              returns_xy: np.ndarray | None = None, belief: np.ndarray | None = None,
              belief_pose: tuple[float, float, float] | None = None) -> np.ndarray:
        """``(H_px, W_px, 3)`` uint8 frame: the map (the belief as a heat map on it), the scan's
        returns and the robot at ``pose``; ``belief_pose``, the pose the belief is about when
        that is another (the env's last scored pose), as a ring."""
        from PIL import Image, ImageDraw

        grid = self.map.grid
        cells = np.broadcast_to(_FREE, grid.shape + (3,)).copy()
        if belief is not None:
            b = np.asarray(belief, dtype=np.float64)
            peak = b.max()
            if peak > 0:
                cells = _heat(np.sqrt(b / peak))  # sqrt: low-mass cells stay visible
        cells = cells.astype(np.uint8)
        cells[grid == 1] = _WALL
        img = np.repeat(np.repeat(cells[::-1], self.ppc, 0), self.ppc, 1)
        if self.ppc >= 6:  # faint cell grid
            img[:: self.ppc, :] = (img[:: self.ppc, :] * 0.85).astype(np.uint8)
            img[:, :: self.ppc] = (img[:, :: self.ppc] * 0.85).astype(np.uint8)
        pil = Image.fromarray(img)
        draw = ImageDraw.Draw(pil)
        (u, v), = self.to_px(np.array([pose[:2]]))
        if returns_xy is not None and len(returns_xy):
            pts = self.to_px(returns_xy)
            for pu, pv in pts[:: max(1, len(pts) // 180)]:
                draw.line([(u, v), (pu, pv)], fill=(120, 170, 230), width=1)
            for pu, pv in pts:
                draw.ellipse([pu - 1.5, pv - 1.5, pu + 1.5, pv + 1.5], fill=(30, 90, 200))
        rp = max(3.0, robot_radius * self.ppc / self.map.cell_size)
        if belief is not None and belief_pose is not None:
            (bu, bv), = self.to_px(np.array([belief_pose[:2]]))
            draw.ellipse([bu - rp, bv - rp, bu + rp, bv + rp], outline=(0, 0, 0), width=2)
        draw.ellipse([u - rp, v - rp, u + rp, v + rp], fill=(40, 160, 70), outline=(0, 60, 20), width=2)
        draw.line([(u, v), (u + 1.6 * rp * math.cos(pose[2]), v - 1.6 * rp * math.sin(pose[2]))],
                  fill=(0, 40, 10), width=3)
        # np.array, not asarray: that is a read-only view of the image's bytes, and callers draw on frames
        return np.array(pil, dtype=np.uint8)

    def show(self, frame: np.ndarray, pause: float) -> None:
        import matplotlib.pyplot as plt

        if self._fig is None:
            plt.ion()
            self._fig, ax = plt.subplots()
            ax.set_axis_off()
            self._im = ax.imshow(frame)
        else:
            self._im.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(pause)

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
