"""The `Localizer` plugin interface.

A localizer turns LiDAR scans (and optionally odometry) into a *belief*: an ``(H, W)``
float64 array over the map's cells, non-negative, summing to 1, zero on occupied cells
(DESIGN §3). Subclasses implement :meth:`_reset` and :meth:`_update`; the public
:meth:`reset` / :meth:`update` validate inputs and outputs so every plugin gets the same
clear errors for free.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from beliefloc_gym.checks import real_array
from beliefloc_gym.lidar import NO_RETURN, LidarSpec
from beliefloc_gym.maps import OccupancyMap
from beliefloc_gym.metrics import divided_by_sum

__all__ = ["Localizer", "NotResetError", "check_scan", "check_scans", "check_odometry", "normalize_belief"]


class NotResetError(RuntimeError, ValueError):
    """A localizer was used before :meth:`Localizer.reset` bound it to a map and sensor (or
    after a reset that failed). A ``RuntimeError`` for the usual "wrong state" handling, and
    a ``ValueError`` like every other bad call of the API."""


def _refuse_bools(value: Any, expected: str) -> None:
    # numpy reads True as 1.0: a mask passed by mistake would be a scan of 1 m returns.
    if isinstance(value, np.ndarray) and value.dtype == np.bool_ or (
            isinstance(value, (list, tuple)) and value and all(isinstance(v, (bool, np.bool_)) for v in value)):
        raise TypeError(f"{expected}, got booleans")


def _check_scan_array(scan: Any, spec: LidarSpec, batch: bool) -> np.ndarray:
    noun, shape = ("scans", f"(N, {spec.bins})") if batch else ("scan", f"({spec.bins},)")
    _refuse_bools(scan, f"{noun} must be ranges in metres (-1 = no return)")
    arr = real_array(scan, f"{noun} must be a numeric array of shape {shape}")
    if (arr.ndim != 2 or arr.shape[1] != spec.bins) if batch else arr.shape != (spec.bins,):
        raise ValueError(f"{noun} must have shape {shape} (LidarSpec.bins), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{noun} {'contain' if batch else 'contains'} NaN or inf; use -1 for bins without a return")
    bad = spec.invalid_values(arr)
    if np.any(bad):
        raise ValueError(
            f"scan values must be -1 (no return) or ranges in [0, {spec.max_range}] m; "
            f"found {arr[bad][:3].tolist()}"
        )
    if spec.min_range > 0.0:
        # A reading below the min range is one the sensor drops: every localizer sees -1
        # there (a copy: the caller's scan is not changed).
        below = spec.below_min_range(arr)
        if np.any(below):
            arr = np.where(below, NO_RETURN, arr)
    return arr


def check_scan(scan: Any, spec: LidarSpec) -> np.ndarray:
    """A scan as a float64 ``(bins,)`` array, or a clear error (wrong length, NaN/inf,
    values that are neither -1 nor a range in [0, max_range] m). Ranges below the spec's
    ``min_range`` come back as -1, what the sensor reports for them."""
    return _check_scan_array(scan, spec, batch=False)


def check_scans(scans: Any, spec: LidarSpec) -> np.ndarray:
    """A batch of scans as a float64 ``(N, bins)`` array, with :func:`check_scan`'s checks."""
    return _check_scan_array(scans, spec, batch=True)


def check_odometry(odometry: Any) -> np.ndarray | None:
    """Odometry as float64 ``(3,)`` (dx, dy in metres, dθ in radians, in the previous robot
    frame), or None."""
    if odometry is None:
        return None
    _refuse_bools(odometry, "odometry must be (dx, dy, dtheta) in metres and radians")
    arr = real_array(odometry, "odometry must be (dx, dy, dtheta)")
    if arr.shape != (3,):
        raise ValueError(f"odometry must have shape (3,) = (dx, dy, dtheta), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("odometry contains NaN or inf")
    return arr


def normalize_belief(belief: np.ndarray, free_mask: np.ndarray) -> np.ndarray:
    """Zero the occupied cells and normalize; an all-zero result becomes uniform over free
    cells (a localizer that rules out everything has no information left), and so does one
    with NaN, inf or negative values (callers that must refuse those check first)."""
    belief, free_mask = np.asarray(belief, dtype=np.float64), np.asarray(free_mask, dtype=bool)
    if belief.shape != free_mask.shape or belief.ndim != 2:
        # np.where broadcast a scalar or one row to the whole map
        raise ValueError(f"belief of shape {belief.shape} for a free mask of shape {free_mask.shape}; "
                         "expected one (H, W) shape for both")
    b = np.where(free_mask, belief, 0.0)
    if not (np.all(np.isfinite(b)) and b.min() >= 0.0):
        b = free_mask.astype(np.float64)
    return _normalized_on_free(b, free_mask)


def _normalized_on_free(b: np.ndarray, free_mask: np.ndarray) -> np.ndarray:
    """A finite belief ``b`` >= 0, zeroed on occupied cells (where not already) and divided
    by its sum; uniform over free cells when no mass is left."""
    b = np.where(free_mask, b, 0.0)
    if not b.max() > 0.0:
        b = free_mask.astype(np.float64)
    return divided_by_sum(b)


class Localizer(ABC):
    """Base class of every localizer.

    ``reset(occupancy_map, lidar_spec) -> prior`` binds the localizer to a map and sensor
    and returns the prior belief; ``update(scan, odometry=None) -> belief`` incorporates
    one scan. With ``odometry=None`` the update is *one-shot*: the belief is computed from
    the prior and this scan alone. With odometry ``(dx, dy, dθ)`` the localizer *tracks*:
    it moves its previous belief by the odometry, then applies the scan.
    """

    name: str = "localizer"

    def __init__(self) -> None:
        self.map: OccupancyMap | None = None
        self.spec: LidarSpec | None = None
        self.belief: np.ndarray | None = None

    # ------------------------------------------------------------------ public API
    def reset(self, occupancy_map: OccupancyMap, lidar_spec: LidarSpec | dict | None = None) -> np.ndarray:
        """Bind to ``occupancy_map`` and ``lidar_spec``; returns the ``(H, W)`` prior."""
        try:
            if not isinstance(occupancy_map, OccupancyMap):
                raise TypeError(f"reset needs an OccupancyMap, got {type(occupancy_map).__name__}")
            spec = LidarSpec.coerce(lidar_spec)
            self.map, self.spec = occupancy_map, spec
            prior = self._reset(occupancy_map, spec)
            self.belief = self._check_output(prior, "prior")
        except BaseException:
            # _reset may have rebuilt part of its state: a half-bound localizer must not
            # answer scans of the new sensor with the old model; nor, when the arguments were
            # refused, with the map and sensor of the reset before, which the caller replaced.
            self.map = self.spec = self.belief = None
            raise
        return self.belief

    def update(self, scan: Any, odometry: Any = None) -> np.ndarray:
        """Incorporate one scan and return the ``(H, W)`` belief.

        ``scan``: ``(bins,)`` mean range per bin in metres, -1 = no return (DESIGN §3).
        ``odometry``: None (one-shot) or ``(dx, dy, dθ)``, the motion since the previous
        scan in the previous robot frame (x forward, y left; metres, metres, radians)."""
        self._require_reset("update")
        assert self.spec is not None
        s = check_scan(scan, self.spec)
        o = check_odometry(odometry)
        self.belief = self._check_output(self._update(s, o), "belief")
        return self.belief

    def update_batch(self, scans: np.ndarray) -> np.ndarray:
        """One-shot beliefs for ``(N, bins)`` scans -> ``(N, H, W)``. Subclasses with a
        batched model override this (after :meth:`_checked_batch`); the default loops over
        :meth:`update`, so the tracking state afterwards is the last scan's one-shot posterior."""
        scans = self._checked_batch(scans)
        if len(scans) == 0:
            assert self.map is not None
            return np.zeros((0,) + self.map.shape)
        return np.stack([self.update(s) for s in scans])

    @property
    def belief_full(self) -> np.ndarray | None:
        """Richer internal state (e.g. ``(K, H, W)`` over headings) when the localizer has one."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"

    # ------------------------------------------------------------------ to implement
    @abstractmethod
    def _reset(self, occupancy_map: OccupancyMap, spec: LidarSpec) -> np.ndarray:
        """Return the prior ``(H, W)`` (unnormalized is fine)."""

    @abstractmethod
    def _update(self, scan: np.ndarray, odometry: np.ndarray | None) -> np.ndarray:
        """Return the new ``(H, W)`` belief (unnormalized is fine)."""

    # ------------------------------------------------------------------ helpers
    def _require_reset(self, what: str) -> None:
        if self.map is None or self.spec is None:
            raise NotResetError(f"{type(self).__name__}.{what} called before reset(occupancy_map, lidar_spec) "
                                f"(or after a reset that failed)")

    def _checked_batch(self, scans: Any) -> np.ndarray:
        """``scans`` as a checked float64 ``(N, bins)`` array for :meth:`update_batch`."""
        self._require_reset("update_batch")
        assert self.spec is not None
        return check_scans(scans, self.spec)

    def _check_output(self, belief: Any, what: str) -> np.ndarray:
        assert self.map is not None
        b = real_array(belief, f"{type(self).__name__} must return a numeric {what} array")
        if b.shape != self.map.shape:
            raise ValueError(f"{type(self).__name__} returned a {what} of shape {b.shape}; "
                             f"the map is {self.map.shape}")
        if not np.all(np.isfinite(b)) or np.any(b < 0):
            raise ValueError(f"{type(self).__name__} returned a {what} with NaN, inf or negative values "
                             f"(expected finite weights >= 0 per cell)")
        return _normalized_on_free(b, self.map.free_mask)   # checked above: not again
