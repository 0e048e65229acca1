"""`MarkovLocalizer`: a grid Bayes filter over (position, heading), two perception models.

    loc = localizers.make("markov", mode="beam")                # or mode="paper"
    prior = loc.reset(occupancy_map, lidar_spec)
    belief = loc.update(scan)                  # one-shot: prior x likelihood of this scan
    belief = loc.update(scan, odometry)        # tracking: motion update, then perception

    # in GridLidarLoc-v0 with motion="random_walk" (the default teleports: zero odometry)
    loc.reset(env.unwrapped.occupancy_map, env.unwrapped.lidar)
    obs, reward, terminated, truncated, info = env.step(loc.update(obs["scan"], obs["odometry"]))

State: the points of a :class:`.model.Lattice` (``subcell`` × ``subcell`` per free cell;
the cell centres in ``paper`` mode) × K headings ``theta_k = 2 pi k / K``. The prior gives
every free cell the same mass (spread evenly over its valid points and headings), as the
environments draw poses. The reported belief is the ``(H, W)`` marginal; ``belief_full``
is the ``(K, H, W)`` marginal over the sub-cell points.

Design of the ``beam`` default (see :mod:`.beam`; chosen on validation seed 7):

* **sub-cell pose**: handled by the lattice itself (6 × 6 points per 10 m cell at 10 m
  range, ``auto_subcell``: spacing <= max range / 6) *and* a range std that grows with
  the lattice spacing and the heading step (``auto_sigma``); the one-shot cell belief is
  the sum over its points, i.e. the likelihood integrated over the cell;
* **heading**: K = 48 states (7.5°), each averaging ``heading_samples`` headings inside
  its bin (``auto``: at least 36 samples in all, so K = 8 gets 5 per state);
* **beams**: every 12th of 720 (60 beams, 6°), each an independent factor (the
  likelihood of ``b`` beams is tempered to ``min(1, 72 / b)`` per beam, so more beams never
  count as more than 72 independent ones): the budget goes to positions, where it buys more;
* **likelihood**: Gaussian hit censored at min/max range (consistent with -1) + uniform,
  in log space, exact table look-ups (1 cm quantization), one cast per point;
* **motion**: per heading layer, translation by the odometry rotated into that heading
  (fractions of a lattice step by linear interpolation, so the mean moves exactly), Gaussian
  blur (odometry noise + the heading bin's lateral spread), heading rotation interpolated
  and blurred the same way, then a 1e-3 uniform floor (kidnapping).

The defaults are sized for the one-shot cost budget. A filter used for tracking alone gains
from a finer lattice: ``subcell=12`` (twice ``auto``) on paper-10x10 is localized within 10
scans in 77.0 % of the tracking study's episodes against 72.0 %, at about 4-6x the time per
step (``benchmarks/results/markov/README.md``).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from beliefloc_gym.checks import check_int, check_real
from beliefloc_gym.lidar import LidarSpec
from beliefloc_gym.maps import OccupancyMap

from ..base import Localizer
from .beam import BeamModel
from .model import Lattice
from .motion import MotionModel
from .paper import PaperModel

__all__ = ["MarkovLocalizer"]

_BEAM_ONLY = ("heading_samples", "subcell", "clearance", "sigma_slope", "sigma_band", "p_rand", "beam_weight", "beams",
              "range_resolution", "parallel")
_PAPER_ONLY = ("n_bins", "bin_width", "original_binning")


#: Weight of the uniform prior mixed into every prediction (lets the filter recover from a kidnapping).
DEFAULT_FLOOR = 1e-3


class MarkovLocalizer(Localizer):
    """Markov (grid Bayes) localization; ``mode="paper"`` (the report's baseline,
    :mod:`.paper`) or ``mode="beam"`` (full per-beam model, :mod:`.beam`).

    Common parameters: ``headings`` K (paper: 8 only), ``sigma`` (m; paper default 30,
    beam default :func:`.beam.auto_sigma`), ``motion`` (a :class:`.motion.MotionModel` or a
    dict of its fields), ``floor`` (weight of the prior mixed into the prediction of every
    update with odometry, zero motion included, so a kidnapped robot is found again). Beam-mode parameters are those of
    :class:`.beam.BeamModel`; paper-mode ones those of :class:`.paper.PaperModel`.
    """

    name = "markov"

    def __init__(self, mode: str = "beam", headings: int | None = None, *, sigma: float | None = None,
                 motion: MotionModel | Mapping[str, float] | None = None, floor: float = DEFAULT_FLOOR,
                 **model_kwargs: Any) -> None:
        super().__init__()
        if mode not in ("beam", "paper"):
            raise ValueError(f"markov mode must be 'beam' or 'paper', got {mode!r}")
        own, other = (_BEAM_ONLY, _PAPER_ONLY) if mode == "beam" else (_PAPER_ONLY, _BEAM_ONLY)
        for key in model_kwargs:
            if key not in own:
                hint = f" (a {'paper' if mode == 'beam' else 'beam'}-mode option)" if key in other else ""
                raise TypeError(f"markov mode {mode!r} got an unexpected option {key!r}{hint}; "
                                f"valid: {sorted(own + ('headings', 'sigma', 'motion', 'floor'))}")
        if headings is None:
            headings = 48 if mode == "beam" else 8
        if mode == "paper" and headings != 8:
            raise ValueError(f"paper mode has exactly 8 headings (N, NE, ..., NW), got headings={headings!r}")
        headings = check_int("headings", headings, 1)
        floor = check_real("floor", floor, 0.0, 1.0, high_open=True)
        if motion is None:
            motion = MotionModel()
        elif isinstance(motion, Mapping):
            motion = MotionModel(**motion)
        elif not isinstance(motion, MotionModel):
            raise TypeError(f"motion must be a MotionModel or a dict of its fields, got {type(motion).__name__}")
        # What the expected scans are built from is read-only: reset() keeps the model of an
        # unchanged map and sensor, so a setting changed afterwards would be silently ignored
        # (motion and floor are read at every update and may change).
        self._mode = mode
        self._K = int(headings)
        self._sigma = sigma
        self._model_kwargs = dict(model_kwargs)
        self.motion = motion
        self.floor = float(floor)
        self.name = f"markov-{mode}"
        self.model: BeamModel | PaperModel | None = None
        self.lattice: Lattice | None = None
        self._bel: np.ndarray | None = None

    @property
    def mode(self) -> str:
        """``"beam"`` or ``"paper"`` (read-only: make a new localizer for another model)."""
        return self._mode

    @property
    def K(self) -> int:
        """Number of heading states (read-only)."""
        return self._K

    @property
    def sigma(self) -> float | None:
        """The model's range std (m) as given; ``None`` = the mode's default (read-only)."""
        return self._sigma

    @property
    def model_kwargs(self) -> dict[str, Any]:
        """The mode's other options as given (a copy: read-only)."""
        return dict(self._model_kwargs)

    # ------------------------------------------------------------------ Localizer API
    def _reset(self, occupancy_map: OccupancyMap, spec: LidarSpec) -> np.ndarray:
        # The expected scans depend only on the map and the sensor: an env loop that resets
        # the filter every episode on the same map keeps them instead of casting them again.
        if self.model is None or self.model.spec != spec or self.model.map != occupancy_map:
            self._build(occupancy_map, spec)
        self._bel = self._prior.copy()
        return self._marginal(self._bel)

    def _build(self, occupancy_map: OccupancyMap, spec: LidarSpec) -> None:
        if self.mode == "beam":
            model: BeamModel | PaperModel = BeamModel(occupancy_map, spec, **dict(
                self._model_kwargs, headings=self.K, sigma=self.sigma))
            lat = model.lattice
        else:
            kw = dict(self._model_kwargs)
            if self.sigma is not None:
                kw["sigma"] = self.sigma
            model = PaperModel(occupancy_map, spec, **kw)
            lat = Lattice(occupancy_map, 1)
        # Every free cell gets the same prior mass, spread over its valid points.
        counts = np.bincount(lat.cells, minlength=occupancy_map.grid.size)
        w = 1.0 / counts[lat.cells]
        prior_pts = w / (w.sum() * self.K)                             # (P,) per heading
        # Assigned together, after everything that can fail: a failed build leaves the
        # previous model, lattice and prior consistent with each other.
        self.model, self.lattice = model, lat
        self._prior = np.broadcast_to(prior_pts, (self.K, lat.n_points)).copy()
        self._log_prior = np.log(self._prior)

    def _update(self, scan: np.ndarray, odometry: np.ndarray | None) -> np.ndarray:
        assert self.model is not None and self.lattice is not None and self._bel is not None
        logb = self.model.loglik(scan, checked=True)   # a fresh array: updated in place below
        if odometry is None:
            logb += self._log_prior
        else:
            with np.errstate(divide="ignore"):
                logb += np.log(self._predict(self._bel, odometry))
        top = logb.max()
        if not math.isfinite(top):  # every state ruled out: nothing is known any more
            self._bel = self._prior.copy()
        else:
            logb -= top
            np.exp(logb, out=logb)
            logb /= logb.sum()
            self._bel = logb
        return self._marginal(self._bel)

    @property
    def belief_full(self) -> np.ndarray | None:
        """``(K, H, W)`` belief over headings ``theta_k = 2 pi k / K`` × cells."""
        if self.map is None or self._bel is None or self.lattice is None:   # unbound (a reset failed)
            return None
        return self.lattice.to_cells(self.lattice.scatter(self._bel))

    # ------------------------------------------------------------------ pieces
    def loglik(self, scan: np.ndarray) -> np.ndarray:
        """``(K, P)`` log-likelihood of ``scan`` for every heading × valid lattice point."""
        self._require_reset("loglik")
        assert self.model is not None
        return self.model.loglik(scan)  # paper: the lattice points are the free cells, row-major

    def _predict(self, bel: np.ndarray, odometry: np.ndarray) -> np.ndarray:
        """Motion update of the compact ``(K, P)`` belief, then the uniform floor."""
        lat = self.lattice
        assert lat is not None
        if np.any(odometry != 0):
            dense = lat.scatter(bel)
            moved = self.motion.apply(dense, lat.valid, lat.spacing, odometry)
            bel = moved.reshape(self.K, -1)[:, lat.flat]
        total = bel.sum()
        bel = bel / total if total > 0 and math.isfinite(total) else self._prior
        return (1.0 - self.floor) * bel + self.floor * self._prior

    def _marginal(self, bel: np.ndarray) -> np.ndarray:
        lat = self.lattice
        assert lat is not None and self.map is not None
        cells = np.bincount(lat.cells, weights=bel.sum(axis=0), minlength=self.map.grid.size)
        return cells.reshape(self.map.shape)

    def __repr__(self) -> str:
        extra = "".join(f", {k}={v!r}" for k, v in self._model_kwargs.items())
        if self.sigma is not None:
            extra += f", sigma={self.sigma!r}"
        if self.floor != DEFAULT_FLOOR:
            extra += f", floor={self.floor!r}"
        if self.motion != MotionModel():
            extra += f", motion={self.motion!r}"
        return f"MarkovLocalizer(mode={self.mode!r}, headings={self.K}{extra})"
