"""`LidarSpec`: what the simulated 360° LiDAR measures and how its scan is binned.

Scan convention (DESIGN §3): ``bins`` values; bin k covers the robot-relative angle
``[-pi + k*D, -pi + (k+1)*D)``, ``D = 2*pi/bins``, counter-clockwise, so bin ``bins//2``
starts straight ahead. A bin holds the mean range (metres) of the returns that fall in it
and ``-1`` where there is none within ``[min_range, max_range]``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..checks import check_real

__all__ = ["LidarSpec", "NO_RETURN", "NOISE_REACH"]

NO_RETURN = -1.0
"""Scan value for a bin without any return (the paper's choice)."""


#: With range noise the sensor casts its rays this many ``noise_std`` beyond ``max_range``
#: (:attr:`LidarSpec.cast_range`): the noise acts on the true range, so a wall just beyond
#: ``max_range`` returns when the noise brings it inside (``P = Phi((max_range - d) / noise_std)``;
#: 6e-16 for a wall 8 sigma out).
NOISE_REACH = 8.0

_FLOAT32_MAX = float(np.finfo(np.float32).max)
# Relative slack of the range limits: a float32 scan rounds a range at a limit to either side.
_FLOAT32_SLACK = 1e-6


@dataclass(frozen=True)
class LidarSpec:
    """A 360° planar LiDAR.

    Attributes
    ----------
    bins: number of scan bins (720 = 0.5° as in the paper).
    rays: rays cast per scan; ``None`` = one ray through each bin centre (paper default).
        With more or fewer rays than bins each return is binned by its nominal angle
        (:meth:`ray_bins`; a ray on the edge between two bins goes to the upper one).
    max_range, min_range: returns outside ``[min_range, max_range]`` (metres) are dropped.
    noise_std: standard deviation (metres) of additive Gaussian range noise per ray. It acts
        on the true range before the range limits: a wall just beyond ``max_range`` returns
        with probability ``Phi((max_range - d) / noise_std)`` (:attr:`cast_range`).
    dropout: probability that a ray returns nothing.
    angle_jitter: standard deviation (radians) of a per-ray random perturbation of the
        direction a ray is cast in. The return is binned by that angle, as the points of a
        point cloud are (:func:`~beliefloc_gym.lidar.scan_from_points`, the paper's
        pipeline), so with one ray per bin some bins get two returns and others none (-1).
    """

    bins: int = 720
    rays: int | None = None
    max_range: float = 10.0
    min_range: float = 0.0
    noise_std: float = 0.0
    dropout: float = 0.0
    angle_jitter: float = 0.0

    def __post_init__(self) -> None:
        def _int(name: str, v: Any) -> None:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"LidarSpec.{name} must be a positive integer, got {v!r}")

        def _float(name: str, v: Any, lo: float = 0.0, hi: float | None = None) -> float:
            # a real number: not a bool (max_range=True is no 1 m LiDAR) nor text ("10")
            return check_real(f"LidarSpec.{name}", v, lo, hi)

        _int("bins", self.bins)
        if self.rays is not None:
            _int("rays", self.rays)
        object.__setattr__(self, "bins", int(self.bins))
        object.__setattr__(self, "rays", None if self.rays is None else int(self.rays))
        for name in ("max_range", "min_range", "noise_std", "angle_jitter"):
            object.__setattr__(self, name, _float(name, getattr(self, name)))
        object.__setattr__(self, "dropout", _float("dropout", self.dropout, 0.0, 1.0))
        if not 0 < self.max_range <= _FLOAT32_MAX:
            raise ValueError(f"LidarSpec.max_range must be in (0, {_FLOAT32_MAX:.4g}] m (scans are "
                             f"float32), got {self.max_range}")
        if self.min_range >= self.max_range:
            raise ValueError(
                f"LidarSpec.min_range ({self.min_range}) must be below max_range ({self.max_range})"
            )

    # ------------------------------------------------------------------ derived
    @property
    def n_rays(self) -> int:
        return self.bins if self.rays is None else self.rays

    @property
    def cast_range(self) -> float:
        """How far (m) the simulated sensor casts its rays: ``max_range``, and with range
        noise :data:`NOISE_REACH` ``noise_std`` farther (at most the float32 maximum), so
        that noise can bring a wall beyond ``max_range`` into range."""
        if self.noise_std == 0.0:
            return self.max_range
        return min(self.max_range + NOISE_REACH * self.noise_std, _FLOAT32_MAX)

    @property
    def bin_width(self) -> float:
        """Angular width of one bin in radians."""
        return 2.0 * math.pi / self.bins

    @property
    def is_exact(self) -> bool:
        """True when the sensor is noiseless and casts one ray per bin centre."""
        return (
            self.n_rays == self.bins       # rays=bins casts the very angles bin_centers() gives
            and self.noise_std == 0.0
            and self.dropout == 0.0
            and self.angle_jitter == 0.0
        )

    def bin_centers(self) -> np.ndarray:
        """Robot-relative angle (radians) of each bin centre, ``(bins,)``."""
        return -math.pi + (np.arange(self.bins) + 0.5) * self.bin_width

    def ray_angles(self) -> np.ndarray:
        """Nominal robot-relative ray angles (radians), ``(n_rays,)``, evenly spaced."""
        n = self.n_rays
        return -math.pi + (np.arange(n) + 0.5) * (2.0 * math.pi / n)

    def ray_bins(self) -> np.ndarray:
        """Bin index of each nominal ray, ``(n_rays,)`` int64, in exact integer arithmetic: ray
        ``k`` at ``(k + 1/2) / n_rays`` of the circle lies in bin ``floor((2k + 1) bins / (2 n_rays))``.
        :meth:`bin_of` of the float ray angles put rays that lie exactly on a bin edge (e.g.
        360 rays over 720 bins) in either neighbour, as rounding fell."""
        k = np.arange(self.n_rays, dtype=np.int64)
        return (2 * k + 1) * self.bins // (2 * self.n_rays)

    def bin_of(self, angles: np.ndarray) -> np.ndarray:
        """Bin index of robot-relative angles (radians, any finite value, wrapped);
        ``ValueError`` for NaN or inf, which lie in no bin."""
        angles = np.asarray(angles, dtype=np.float64)
        if not np.isfinite(angles).all():
            # floor/mod give them the index -2**63, which the binning kernel writes out of bounds
            raise ValueError(f"angles must be finite radians, got {np.count_nonzero(~np.isfinite(angles))} "
                             f"NaN or infinite value(s)")
        k = np.floor((angles + math.pi) / self.bin_width)
        return np.mod(k, self.bins).astype(np.int64)

    def invalid_values(self, scans: np.ndarray) -> np.ndarray:
        """Boolean mask of scan values that are neither ``NO_RETURN`` nor a range in
        ``[0, max_range]`` m (relative slack 1e-6 for float32 rounding); NaN is not flagged
        here (check finiteness first). The one definition every scan validator uses."""
        a = np.asarray(scans)
        return (a != NO_RETURN) & ((a < 0.0) | (a > self.max_range * (1 + _FLOAT32_SLACK)))

    def below_min_range(self, scans: np.ndarray) -> np.ndarray:
        """Boolean mask of ranges in ``[0, min_range)`` m (the same relative slack): returns
        this sensor drops, so they read as ``NO_RETURN`` (a real sensor's data may hold them;
        the simulated one never does). All False when ``min_range`` is 0."""
        a = np.asarray(scans)
        return (a >= 0.0) & (a < self.min_range * (1 - _FLOAT32_SLACK))

    # ------------------------------------------------------------------ (de)serialization
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LidarSpec":
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - fields
        if unknown:
            raise ValueError(f"unknown LidarSpec field(s) {sorted(unknown)}; valid: {sorted(fields)}")
        return cls(**dict(d))

    @classmethod
    def coerce(cls, value: "LidarSpec | Mapping[str, Any] | None") -> "LidarSpec":
        """Accept a spec, a dict of its fields, or None (defaults)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            return cls.from_dict(value)
        raise TypeError(f"lidar must be a LidarSpec or a dict of its fields, got {type(value).__name__}")
