"""Motion update of the Markov filter: move a ``(K, Hn, Wn)`` belief by odometry.

The belief lives on the lattice of :class:`.model.Lattice` (spacing ``a = s / n`` m) × K
headings ``theta_k = 2 pi k / K``. Odometry ``(dx, dy, dtheta)`` is the motion in the
*previous* robot frame (DESIGN §5), so

1. **translate** every heading layer ``k`` by the displacement rotated into the world
   frame for that heading, ``R(theta_k) (dx, dy) / a`` lattice units: the integer part is
   a shift, the fractional part ``f`` a linear interpolation between the two neighbouring
   points per axis (so the mass moves by exactly the displacement on average, and spreads
   by ``f (1 - f)`` per axis), and a zero-mean Gaussian blur whose covariance sums (i) the
   odometry noise (isotropic, ``trans_per_m`` × distance) and (ii) the heading's spread
   inside its bin (lateral, ``distance * (2 pi / K) / sqrt(12)``). Mass that lands on an
   invalid point (a wall, outside) is dropped: odometry from a collision-resolved
   simulator never moves the robot into a wall, so those hypotheses are refuted.
2. **rotate** the headings by ``dtheta / (2 pi / K)`` layers (circular), interpolated and
   blurred the same way with ``rot_per_rad * |dtheta| + rot_per_m * distance``.
3. mix in a small uniform floor (done by the caller), so the filter can recover from a
   kidnapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba as nb
import numpy as np

from beliefloc_gym.checks import check_real

__all__ = ["MotionModel", "translate_layers", "rotate_headings", "translate_plan", "rotation_taps"]


@nb.njit(cache=True, nogil=True)
def _translate(bel, valid, base_r, base_c, kernels, half, out):
    """out[k, i + base_r[k] + a - half, j + base_c[k] + b - half] += bel[k, i, j] * kernels[k, a, b],
    then zero on ``~valid``.

    Each output row gathers whole shifted source rows, one kernel tap at a time, so the
    inner loop runs over contiguous memory. The taps go in descending (a, b), which adds the
    sources of every output point in ascending (i, j): the order of the plain scatter over
    sources, so the result is the same to the last bit."""
    K, H, W = bel.shape
    L = 2 * half + 1
    for k in range(K):
        for ti in range(H):
            out_row = out[k, ti]
            for a in range(L - 1, -1, -1):
                i = ti - (base_r[k] + a - half)
                if i < 0 or i >= H:
                    continue
                src_row = bel[k, i]
                for b in range(L - 1, -1, -1):
                    dc = base_c[k] + b - half
                    c0 = max(0, dc)
                    n = min(W, W + dc) - c0
                    if n <= 0:
                        continue
                    w = kernels[k, a, b]
                    dst = out_row[c0:c0 + n]
                    src = src_row[c0 - dc:c0 - dc + n]
                    # 1-D slices indexed by a range: numba drops its negative-index checks
                    # (indexing the 3-D arrays here was slower than the old scatter)
                    for t in range(n):
                        dst[t] += src[t] * w
            for j in range(W):
                if not valid[ti, j]:
                    out_row[j] = 0.0
    return out


@nb.njit(cache=True, nogil=True)
def _roll_sum(bel, shifts, weights, out):
    """out[k] += sum_o weights[o] * bel[(k - shifts[o]) mod K] (heading axis 0, in the order of o)."""
    K, H, W = bel.shape
    for k in range(K):
        dst = out[k]
        for o in range(shifts.shape[0]):
            src = bel[(k - shifts[o]) % K]
            w = weights[o]
            for i in range(H):
                for j in range(W):
                    dst[i, j] += w * src[i, j]
    return out


#: The motion noise is integrated over a symmetric grid of standard-normal points within
#: +-Z_REACH standard deviations (99.9 % of the variance), spaced at most Z_STEP standard
#: deviations (a grid that fine has the variance of the Gaussian it samples, to rounding)
#: and Z_STEP lattice units (so a blur wider than a lattice step stays smooth; along an
#: axis two steps wide or more, WIDE_STEP_2D lattice units in the 2-D translation and one
#: lattice step for the heading, see :func:`_axis_grid`).
Z_REACH, Z_STEP = 4.0, 0.5

#: Spacing (lattice units) of the translation's noise points along an axis two lattice
#: units wide or more. The points lie on the noise ellipse's axes, which a diagonal heading
#: turns against the lattice, and each is shared among its four lattice neighbours: a
#: turned grid one lattice unit apart leaves a moire in the kernel (off its definition by
#: up to 27 % of its peak for sd 3-15 at 45 degrees; 4 % at half a unit). On the heading
#: circle (1-D) points one layer apart are exact and keep that spacing.
WIDE_STEP_2D = 0.5


def _axis_grid(sd: float, widest_sd: float, reach: float | None = None,
               wide_step: float = 1.0) -> tuple[np.ndarray, float, bool]:
    """Standard-normal points ``z`` (spacing ``step`` standard deviations) for one axis of
    a blur of ``sd`` lattice units whose widest axis is ``widest_sd``, the sum of their
    weights ``exp(-z^2 / 2)`` over the whole +-Z_REACH grid, and whether some were left out.
    The spacing: while the widest axis is under two lattice units, one spacing serves both
    axes, Z_STEP standard deviations and at most Z_STEP lattice units along the widest
    axis; from two lattice units on, each axis is spaced on its own, Z_STEP standard
    deviations and at most ``wide_step`` lattice units apart (one for the heading, the
    translation's :data:`WIDE_STEP_2D`; so a narrow axis beside a wide one, or a blur of 50
    units, does not get millions of points per layer). ``reach``: points that
    move farther than this (lattice units, along an axis of ``sd``) are left out: they
    leave the lattice anyway."""
    if widest_sd < 2.0:
        step = Z_STEP / max(1.0, widest_sd)
    elif sd > 0:
        step = min(Z_STEP, wide_step / sd)
    else:
        step = Z_STEP
    z = np.arange(-math.ceil(Z_REACH / step), math.ceil(Z_REACH / step) + 1) * step
    total = float(np.exp(-0.5 * z * z).sum())
    if reach is not None and sd * Z_REACH > reach:
        return z[np.abs(z) * sd <= reach], total, True
    return z, total, False


def _splat(frac: np.ndarray, axes: np.ndarray, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, int]:
    """Kernels ``(K, L, L)`` on the integer offsets ``[-half, half]^2`` (and ``half``) of the
    points ``x = frac[k] + axes[k] @ z`` (rows, cols; lattice units) with weights ``w``
    ``(N,)``, each point shared among its four lattice neighbours by bilinear interpolation.
    Linear interpolation reproduces linear functions, so a kernel's mean is its points'
    mean. Layers go a few at a time, so that a wide blur's many points fit in memory."""
    K, N = frac.shape[0], z.shape[0]
    # The window: the farthest any point can land (|axes z| <= sum of |axes| columns * |z|max).
    extent = np.abs(axes) @ np.abs(z).max(axis=0, initial=0.0)             # (K, 2)
    half = int(math.floor(max(float((frac + extent).max(initial=0.0)), float((extent - frac).max(initial=0.0))))) + 1
    L = 2 * half + 1
    out = np.zeros((K, L, L))
    step = max(1, 1_000_000 // max(1, N))
    for k0 in range(0, K, step):
        ks = slice(k0, min(K, k0 + step))
        n = ks.stop - ks.start
        x = frac[ks, None, :] + z @ axes[ks].transpose(0, 2, 1)            # (n, N, 2)
        lo = np.floor(x)
        t = x - lo
        lo = lo.astype(np.int64) + half
        flat = np.zeros(n * L * L)
        layer = (np.arange(n) * L * L)[:, None]
        for dr in (0, 1):
            wr = t[..., 0] if dr else 1.0 - t[..., 0]
            for dc in (0, 1):
                wc = t[..., 1] if dc else 1.0 - t[..., 1]
                idx = layer + (lo[..., 0] + dr) * L + (lo[..., 1] + dc)
                flat += np.bincount(idx.ravel(), weights=(w * wr * wc).ravel(), minlength=flat.size)
        out[ks] = flat.reshape(n, L, L)
    return out, half


def translate_plan(shift_rc: np.ndarray, covs: np.ndarray,
                   reach: float | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Integer shifts ``(K, 2)``, kernels ``(K, L, L)`` and half-width of
    :func:`translate_layers`. Kernel k is the expected bilinear interpolation of the point
    ``frac[k] + e``, ``e ~ N(0, covs[k])`` (``frac`` the fractional part of the shift):
    its mean is exactly ``frac[k]`` and its covariance ``covs[k]`` plus the interpolation's
    own spread (``f (1 - f)`` per axis without noise, at most 1/4), for a noise of any
    size, below a lattice step too. ``reach`` (lattice units): noise that moves a point
    farther is left out (see :func:`_axis_grid`)."""
    base = np.floor(shift_rc).astype(np.int64)
    frac = shift_rc - base
    vals, vecs = np.linalg.eigh(covs)
    sd = np.sqrt(np.maximum(vals, 0.0))                        # a rank-deficient blur is fine
    if reach is not None:
        # Cut absurd noise at 4 reaches: a blur that wide is flat across the lattice to 4 %
        # (the grid outgrew memory for trans_per_m = 1e3).
        sd = np.minimum(sd, 4.0 * reach)
    # One grid for all layers, per axis of the ellipses (eigh sorts them), as fine as the
    # widest layer needs; each layer maps it onto its own ellipse: e = V diag(sd) z.
    widest = float(sd.max(initial=0.0))
    (z0, s0, cut0), (z1, s1, cut1) = (_axis_grid(float(sd[:, i].max(initial=0.0)), widest, reach,
                                                 WIDE_STEP_2D) for i in range(2))
    z = np.stack(np.meshgrid(z0, z1, indexing="ij"), axis=-1).reshape(-1, 2)
    w = np.exp(-0.5 * (z ** 2).sum(axis=1))
    # Normalized over the whole grid, the points left out included: the grid is a product,
    # so its sum is s0 * s1 (w.sum() where nothing is left out, to the bit as it always was).
    w /= s0 * s1 if cut0 or cut1 else w.sum()
    kernels, half = _splat(frac, vecs * sd[:, None, :], z, w)
    return base, kernels, half


def translate_layers(bel: np.ndarray, valid: np.ndarray, shift_rc: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Move layer k of ``bel`` ``(K, H, W)`` by ``shift_rc[k]`` = (rows, cols) lattice units
    (fractions by linear interpolation) with a Gaussian blur of covariance ``covs[k]``
    (2x2, lattice units²); zero on ``~valid``. Not renormalized."""
    # Noise that moves a point farther than this from where the shift takes it leaves the
    # lattice from anywhere on it.
    reach = math.hypot(*bel.shape[1:]) + float(np.hypot(shift_rc[:, 0], shift_rc[:, 1]).max(initial=0.0)) + 1.0
    base, kernels, half = translate_plan(shift_rc, covs, reach=reach)
    if 2 * half + 1 > FFT_KERNEL:
        return _translate_fft(bel, valid, base, kernels, half)
    return _translate(np.ascontiguousarray(bel), valid, base[:, 0].copy(), base[:, 1].copy(), kernels, half,
                      np.zeros_like(bel))


#: Kernel width (lattice points) from which the translation is an FFT convolution: the
#: direct loop costs L^2 per point (a 50 m odometry with trans_per_m = 1 on paper-50x50,
#: a blur of 50 lattice steps, took 16 s an update; 4.4 s now, most of it the kernel).
FFT_KERNEL = 31


def _translate_fft(bel: np.ndarray, valid: np.ndarray, base: np.ndarray, kernels: np.ndarray,
                   half: int) -> np.ndarray:
    """:func:`_translate` as a zero-padded FFT convolution per layer (equal to rounding)."""
    K, H, W = bel.shape
    L = kernels.shape[1]
    shape = (H + L - 1, W + L - 1)
    full = np.fft.irfft2(np.fft.rfft2(bel, shape) * np.fft.rfft2(kernels, shape), shape)
    out = np.zeros_like(bel)
    for k in range(K):
        # full[k][i + a, j + b] sums bel[i, j] * kernel[a, b]; the target is i + a - half + base.
        r0, c0 = half - int(base[k, 0]), half - int(base[k, 1])
        rs, cs = slice(max(0, r0), min(shape[0], r0 + H)), slice(max(0, c0), min(shape[1], c0 + W))
        if rs.start < rs.stop and cs.start < cs.stop:
            out[k, rs.start - r0:rs.stop - r0, cs.start - c0:cs.stop - c0] = full[k, rs, cs]
    np.maximum(out, 0.0, out=out)               # FFT rounding leaves -1e-18 where there is nothing
    out[:, ~valid] = 0.0
    return out


def rotation_taps(shift: float, var: float, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer layer shifts and weights of :func:`rotate_headings`: the expected linear
    interpolation of ``shift + e``, ``e ~ N(0, var)`` (mean exactly ``shift``; taps of
    weight <= 1e-12 dropped). Taps a whole turn apart act on the same layer, so a window
    longer than the circle is folded onto the K layers: the Gaussian wrapped around it."""
    base = math.floor(shift)
    sd = math.sqrt(var)
    z, _, _ = _axis_grid(sd, sd)
    w = np.exp(-0.5 * z * z)
    w /= w.sum()
    x = shift - base + sd * z
    lo = np.floor(x)
    t = x - lo
    lo = lo.astype(np.int64)
    first = int(lo.min())
    taps = (np.bincount(lo - first, weights=w * (1.0 - t), minlength=int(lo.max()) - first + 2)
            + np.bincount(lo + 1 - first, weights=w * t, minlength=int(lo.max()) - first + 2))
    o = first + np.arange(taps.size)
    if o.size > K:
        taps = np.bincount(o % K, weights=taps, minlength=K)
        o = np.arange(K)
    keep = taps > 1e-12
    return (base + o[keep]).astype(np.int64), taps[keep]


def rotate_headings(bel: np.ndarray, shift: float, var: float) -> np.ndarray:
    """Circularly shift the heading axis (0) of ``bel`` by ``shift`` layers (float; fractions
    by linear interpolation) with a Gaussian blur of variance ``var`` (layers²)."""
    shifts, weights = rotation_taps(shift, var, bel.shape[0])
    return _roll_sum(np.ascontiguousarray(bel), shifts, weights, np.zeros_like(bel))


@dataclass(frozen=True)
class MotionModel:
    """Odometry noise the filter assumes (std per unit motion, like
    :class:`beliefloc_gym.OdometryNoise`, deliberately a bit wider than the simulator's
    defaults: an overconfident motion model loses the robot, a wide one only blurs).

    ``trans_per_m`` (m per m travelled, each axis), ``rot_per_rad`` (rad per rad turned),
    ``rot_per_m`` (rad per m travelled), ``floor_trans`` (m): extra position noise on every
    step that translates (a turn in place gets none, as the simulator's odometry has no
    position noise there), ``floor_rot`` (rad): extra heading noise on every step that
    translates or turns.
    """

    trans_per_m: float = 0.1
    rot_per_rad: float = 0.1
    rot_per_m: float = 0.02
    floor_trans: float = 0.0
    floor_rot: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_real(f"MotionModel.{f.name}", getattr(self, f.name), 0.0)

    def translation(self, odometry: np.ndarray, K: int, spacing: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Per heading layer ``theta_k``, the shift ``(K, 2)`` (rows, cols; lattice units of
        ``spacing`` m) and blur covariance ``(K, 2, 2)`` of :func:`translate_layers` for
        ``odometry`` (dx, dy, dtheta); None when it does not translate."""
        dx, dy = float(odometry[0]), float(odometry[1])
        dist = math.hypot(dx, dy)
        if dist == 0:
            return None
        th = 2.0 * math.pi * np.arange(K) / K
        wx = np.cos(th) * dx - np.sin(th) * dy                      # world displacement (m)
        wy = np.sin(th) * dx + np.cos(th) * dy
        shift = np.stack([wy, wx], axis=-1) / spacing               # (rows, cols)
        s_iso = (self.trans_per_m * dist + self.floor_trans) / spacing
        s_lat = dist * (2.0 * math.pi / K) / math.sqrt(12.0) / spacing
        ux, uy = wx / dist, wy / dist                               # motion direction
        # lateral unit vector (row, col) = (ux, -uy) for direction (row, col) = (uy, ux)
        lat = np.stack([ux, -uy], axis=-1)
        covs = s_iso ** 2 * np.eye(2)[None] + s_lat ** 2 * lat[:, :, None] * lat[:, None, :]
        return shift, covs

    def rotation(self, odometry: np.ndarray, K: int) -> tuple[float, float] | None:
        """The heading shift (layers) and blur variance (layers²) of :func:`rotate_headings`
        for ``odometry``; None when the robot did not move."""
        dx, dy, dth = (float(v) for v in odometry)
        dist = math.hypot(dx, dy)
        if dist == 0 and dth == 0:
            return None
        s_rot = self.rot_per_rad * abs(dth) + self.rot_per_m * dist + self.floor_rot
        step = 2.0 * math.pi / K
        # Whole turns change nothing but the noise (math.remainder keeps dth in [-pi, pi]
        # bit-identical and keeps the layer shift an exact small integer for any dth). A
        # blur wider than 4 K layers is a uniform heading already; capping it there keeps
        # the variance finite for any dth (1e200 rad overflowed).
        return math.remainder(dth, 2.0 * math.pi) / step, min(s_rot / step, 4.0 * K) ** 2

    def apply(self, bel: np.ndarray, valid: np.ndarray, spacing: float, odometry: np.ndarray) -> np.ndarray:
        """The motion update of ``bel`` ``(K, Hn, Wn)`` (lattice ``spacing`` m) by
        ``odometry`` (dx, dy, dtheta); returns the unnormalized moved belief."""
        K = bel.shape[0]
        if math.hypot(float(odometry[0]), float(odometry[1])) > math.hypot(*valid.shape) * spacing:
            # Farther than across the map is no motion within it: every hypothesis is
            # refuted (the caller restarts from the prior). The blur kernels, which grow with
            # the distance, are not built.
            return np.zeros_like(bel)
        move = self.translation(odometry, K, spacing)
        if move is not None:
            bel = translate_layers(bel, valid, *move)
        turn = self.rotation(odometry, K)
        if turn is not None:
            bel = rotate_headings(bel, *turn)
        return bel
