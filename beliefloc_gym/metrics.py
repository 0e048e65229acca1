"""Scoring a belief against the true cell (DESIGN §3, paper eq. 5).

* **cell error**: the expected position ``sum(center(cell) * Bel(cell))`` falls in some cell;
  the error is the L2 distance between that cell's (row, col) and the true cell's, in cells.
* **top-k**: the true cell is among the k most probable cells; probabilities within a
  relative :data:`TIE_RTOL` of each other are tied.
* **log-likelihood**: ``log Bel(true cell)``.

All functions take a single belief ``(H, W)`` or a batch ``(N, H, W)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .checks import check_int, check_real, real_array

__all__ = ["TIE_RTOL", "as_belief", "divided_by_sum", "expected_cell", "cell_error", "top_k", "log_likelihood",
           "entropy", "score"]

#: Probabilities ``p`` and ``q`` with ``|p - q| <= TIE_RTOL * p`` are tied (top-k, argmax).
#: Two cells a map's symmetry makes equally likely come out of a filter a few rounding
#: errors apart (sums in another order, another FFT or batch position), so exact equality
#: made top-1 depend on last bits: perturbing a likelihood table by 2e-15 moved one stored
#: top-1 from 0.107 to 0.098. 1e-6 is a few float32 ulps (1.2e-7), for localizers that
#: compute in float32, and a log-likelihood difference of 1e-6 nats, far below evidence.
TIE_RTOL = 1e-6


def as_belief(belief: object, shape: tuple[int, int], *, name: str = "belief") -> np.ndarray:
    """Validate and normalize a belief: a finite, non-negative ``shape`` array with positive
    mass. Returns a float64 copy that sums to 1. Raises TypeError/ValueError otherwise."""
    arr = real_array(belief, f"{name} must be a numeric array of shape {tuple(shape)}")
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have the map's shape {tuple(shape)} (rows, cols), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf; expected finite probabilities")
    if arr.min() < 0.0:
        raise ValueError(f"{name} has negative entries (min {arr.min():.3g}); probabilities must be >= 0")
    if arr.max() == 0.0:
        raise ValueError(f"{name} has no mass (all zero); expected a distribution over cells")
    return divided_by_sum(arr)


def _checked(belief: np.ndarray) -> np.ndarray:
    """``belief`` ``(H, W)`` or ``(N, H, W)`` as float64, or a ValueError when one of them
    has NaN/inf, negative entries or no mass (such a belief has no expected position)."""
    b = real_array(belief, "a belief must be a numeric array of shape (H, W) or (N, H, W)")
    if b.ndim < 2:
        raise ValueError(f"a belief must have shape (H, W) or (N, H, W), got {b.shape}")
    # C order, so that every sum below runs in the same order whatever the caller's layout
    # (a transposed or strided belief summed in memory order: its normalized values, and so
    # its log-likelihood, differed in the last bit)
    b = np.ascontiguousarray(b, dtype=np.float64)
    bad = _bad_beliefs(_rows(b))
    if np.any(bad):
        where = "" if b.ndim == 2 else f" (batch index {np.flatnonzero(bad)[:5].tolist()})"
        raise ValueError(f"belief{where} has NaN/inf, negative entries or no mass; expected finite "
                         f"probabilities >= 0 with a positive sum")
    return b


def _rows(b: np.ndarray) -> np.ndarray:
    """``(..., H, W)`` as a C-contiguous ``(n, H * W)`` float64 array (a view when it can be),
    the layout the compiled kernels take."""
    n = int(np.prod(b.shape[:-2], dtype=np.int64))     # not -1: an (H, 0) belief has no cells
    return np.ascontiguousarray(b.reshape((n, b.shape[-2] * b.shape[-1])), dtype=np.float64)


@nb.njit(cache=True, nogil=True)
def _bad_beliefs(rows: np.ndarray) -> np.ndarray:
    """Per row: True when an entry is NaN, inf or negative, or every entry is 0. One pass,
    where ``max`` and ``min`` over the batch were two; counted without branches, so that
    LLVM vectorizes the loop."""
    n, m = rows.shape
    bad = np.empty(n, dtype=np.bool_)
    for i in range(n):
        invalid = 0
        mass = 0
        for j in range(m):
            v = rows[i, j]
            invalid += not (0.0 <= v < np.inf)     # NaN fails both comparisons
            mass += v > 0.0
        bad[i] = invalid > 0 or mass == 0
    return bad


def _normalized(belief: np.ndarray) -> np.ndarray:
    """Each ``(H, W)`` belief, checked by :func:`_checked`, divided by its sum."""
    return divided_by_sum(_checked(belief))


def divided_by_sum(b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Each ``(H, W)`` of a float64 belief (finite, >= 0, positive mass: the callers check)
    divided by its sum, into ``out`` if given (``out=b`` divides in place)."""
    with np.errstate(over="ignore"):   # an overflowing sum takes the path below
        total = b.sum(axis=(-2, -1), keepdims=True)
    if np.all(np.isfinite(total) & (total >= np.finfo(np.float64).tiny)):
        return np.divide(b, total, out=out)
    # A finite belief whose sum overflows (entries near 1e308) or is subnormal: dividing by
    # the peak first keeps the sum within [1, H*W] and the ratios exact.
    b = np.divide(b, b.max(axis=(-2, -1), keepdims=True), out=out)
    return np.divide(b, b.sum(axis=(-2, -1), keepdims=True), out=b)


def _expected_cell_of(b: np.ndarray) -> np.ndarray:
    h, w = b.shape[-2:]
    # Marginal over rows, then its mean: a product and numpy's pairwise sum, not ``@``. BLAS
    # sums a batch (gemv) and one belief (dot) in different orders, and other orders on other
    # CPUs, and a mean exactly on a cell edge (a belief symmetric about it) then fell in either
    # cell by rounding: chunking moved 21-24 of 200 such beliefs to the other cell.
    er = (b.sum(axis=-1) * (np.arange(h) + 0.5)).sum(axis=-1)
    ec = (b.sum(axis=-2) * (np.arange(w) + 0.5)).sum(axis=-1)
    return np.stack([np.floor(er), np.floor(ec)], axis=-1).astype(np.int64)


def _cell_error_of(b: np.ndarray, cells: np.ndarray) -> np.ndarray | float:
    d = _expected_cell_of(b) - cells
    err = np.sqrt((d.astype(np.float64) ** 2).sum(axis=-1))
    return float(err) if np.ndim(err) == 0 else err


def expected_cell(belief: np.ndarray) -> np.ndarray:
    """(row, col) of the cell containing the belief's expected position; ``(..., 2)`` int."""
    return _expected_cell_of(_normalized(belief))


def cell_error(belief: np.ndarray, true_cell: np.ndarray) -> np.ndarray | float:
    """Paper eq. 5: L2 distance in cells between the expected-position cell and the truth."""
    return _cell_error_of(_normalized(belief), _true_cells(belief, true_cell))


def _true_cells(belief: np.ndarray, true_cell: np.ndarray) -> np.ndarray:
    """``true_cell`` as int64 ``(..., 2)`` (row, col) matching the belief's batch shape,
    inside the map; a ValueError otherwise (an index past the edge would wrap to another cell)."""
    h, w = np.shape(belief)[-2:]
    tc = np.asarray(true_cell)
    if tc.shape != np.shape(belief)[:-2] + (2,) or not np.issubdtype(tc.dtype, np.integer):
        raise ValueError(f"true cell(s) must be integer (row, col) of shape {np.shape(belief)[:-2] + (2,)}, "
                         f"got {tc.dtype} {tc.shape}")
    rows, cols = tc[..., 0], tc[..., 1]
    if np.any((rows < 0) | (rows >= h) | (cols < 0) | (cols >= w)):
        raise ValueError(f"true cell(s) outside the {h}x{w} map: {tc.reshape(-1, 2)[:3].tolist()}...")
    return tc.astype(np.int64)


def _flat_index(belief: np.ndarray, true_cell: np.ndarray) -> np.ndarray:
    tc = _true_cells(belief, true_cell)
    return tc[..., 0] * np.shape(belief)[-1] + tc[..., 1]


def top_k(belief: np.ndarray, true_cell: np.ndarray, k: int = 1) -> np.ndarray | float:
    """Top-k accuracy: 1 where the true cell is among the ``k`` most probable cells.

    Ties are broken uniformly at random *in expectation*: with ``g`` cells more probable
    than the true one and ``e`` cells (itself included) tied with it (within a relative
    :data:`TIE_RTOL`), the score is ``clip((k - g) / e, 0, 1)``. So a uniform belief over n
    cells scores 1/n, not 1, and so does one whose n top cells differ by rounding errors.
    The tie set is the one around the true cell's value, so where values form a chain each
    within TIE_RTOL of the next, neighbours in the chain see different sets (one of 2,000
    default-beam beliefs on paper-10x10 scores otherwise than by a partition into tie groups,
    which would need a sort per belief).
    """
    k = _checked_k(k)
    b = _checked(belief)
    return _top_k_of(b, _flat_index(b, true_cell), k)


def _checked_k(k: object) -> int:
    try:
        return check_int("k", k, 1)
    except TypeError as exc:            # k=1.5 is a bad value of k, like k=0
        raise ValueError(str(exc)) from None


def _flat(b: np.ndarray) -> np.ndarray:
    """``(..., H, W)`` as ``(..., H * W)``; ``(-1,)`` would fail on an empty batch."""
    return b.reshape(b.shape[:-2] + (b.shape[-2] * b.shape[-1],))


def _rank_of(b: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How many cells are more probable than the true one (``greater``), and how many are
    tied with it, itself included (``equal``), each ``b.shape[:-2]``."""
    greater, equal = _rank_kernel(_rows(b), np.ascontiguousarray(np.ravel(idx), dtype=np.int64), TIE_RTOL)
    return greater.reshape(b.shape[:-2]), equal.reshape(b.shape[:-2])


@nb.njit(cache=True, nogil=True)
def _rank_kernel(rows: np.ndarray, idx: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row ``p``: ``#{j : p[j] > p[t](1 + rtol)}`` and ``#{j : p[j] >= p[t](1 - rtol)}`` minus
    that, with ``t = idx[row]``. One pass without temporaries: numpy's two comparisons and
    two sums over the batch took 6x as long (56x56 beliefs)."""
    n = rows.shape[0]
    greater = np.empty(n, dtype=np.int64)
    equal = np.empty(n, dtype=np.int64)
    for i in range(n):
        p_true = rows[i, idx[i]]
        hi = p_true * (1.0 + rtol)      # p_true near the float64 maximum: hi = inf is right
        lo = p_true * (1.0 - rtol)
        g = 0
        e = 0
        for j in range(rows.shape[1]):     # indexed, not iterated: numba vectorizes this form
            g += rows[i, j] > hi
            e += rows[i, j] >= lo
        greater[i] = g
        equal[i] = e - g
    return greater, equal


def _top_k_from_rank(greater: np.ndarray, equal: np.ndarray, k: int) -> np.ndarray | float:
    score = np.clip((k - greater) / equal, 0.0, 1.0)
    return float(score) if np.ndim(score) == 0 else score


def _top_k_of(b: np.ndarray, idx: np.ndarray, k: int) -> np.ndarray | float:
    return _top_k_from_rank(*_rank_of(b, idx), k)


def _log_likelihood_of(b: np.ndarray, idx: np.ndarray, floor: float) -> np.ndarray | float:
    flat = _flat(b)
    p = np.take_along_axis(flat, np.asarray(idx)[..., None], axis=-1)[..., 0]
    with np.errstate(divide="ignore"):
        ll = np.log(np.maximum(p, floor))
    return float(ll) if np.ndim(ll) == 0 else ll


def log_likelihood(belief: np.ndarray, true_cell: np.ndarray, floor: float = 0.0) -> np.ndarray | float:
    """``log Bel(true cell)`` of the normalized belief, with the probability clipped at
    ``floor`` in [0, 1] (0 gives ``-inf`` for zero mass)."""
    floor = check_real("floor", floor, 0.0, 1.0)     # floor=2 gave a positive log-likelihood
    return _log_likelihood_of(_normalized(belief), _flat_index(belief, true_cell), floor)


def score(belief: np.ndarray, true_cell: np.ndarray, floor: float = 0.0, *, checked: bool = False,
          top: tuple[int, ...] = (1,), with_entropy: bool = False) -> dict[str, np.ndarray | float]:
    """``cell_error``, ``top{k}`` for each k in ``top``, ``log_likelihood`` (with ``floor``)
    and, with ``with_entropy``, ``entropy`` of one belief ``(H, W)`` or a batch, checked and
    normalized once (the evaluation harness scores every step this way). ``checked=True``
    skips both: for a belief :func:`as_belief` returned and a true cell known to be in the
    map (the env's step, where the checks would double its cost)."""
    if checked:
        b, cells = belief, np.asarray(true_cell, dtype=np.int64)
    else:
        floor = check_real("floor", floor, 0.0, 1.0)
        b = _normalized(belief)
        cells = _true_cells(b, true_cell)
    return _scores(b, cells, floor, top, with_entropy)


def _score_in_place(belief: np.ndarray, true_cell: np.ndarray, floor: float = 0.0, *,
                    top: tuple[int, ...] = (1,), with_entropy: bool = False,
                    scratch: np.ndarray | None = None) -> dict[str, np.ndarray | float]:
    """:func:`score` of a float64 C-contiguous batch ``(N, H, W)`` that is checked, then
    **normalized in place**, with ``scratch`` (float64, at least ``belief.size`` entries) as
    the entropy's work space: the evaluation harness scores its own reused buffers this way.
    The same numbers to the bit as :func:`score`, without its two fresh arrays of the batch's
    size per call. Whether those cost anything depends on the allocator's state: in a process
    where glibc handed out fresh pages for them (a page fault per 4 KiB), scoring 41 beliefs of
    56x56 took 65 us per belief against 32 in place (AMD EPYC VM); in
    ``benchmarks/bench_evaluation.py`` the harness time per step came out the same either way
    (four alternating runs each), so its allocations were served without new pages there."""
    if (not isinstance(belief, np.ndarray) or belief.dtype != np.float64 or belief.ndim != 3
            or not belief.flags.c_contiguous or not belief.flags.writeable):
        raise TypeError("_score_in_place takes a writeable C-contiguous float64 (N, H, W) array; "
                        "use score() for anything else")
    floor = check_real("floor", floor, 0.0, 1.0)
    b = divided_by_sum(_checked(belief), out=belief)
    cells = _true_cells(b, true_cell)
    return _scores(b, cells, floor, top, with_entropy, scratch)


def _scores(b: np.ndarray, cells: np.ndarray, floor: float, top: tuple[int, ...], with_entropy: bool,
            scratch: np.ndarray | None = None) -> dict[str, np.ndarray | float]:
    """The scores of normalized beliefs ``b`` against int64 ``cells`` (see :func:`score`)."""
    ks = [_checked_k(k) for k in top]
    idx = cells[..., 0] * b.shape[-1] + cells[..., 1]
    out = {"cell_error": _cell_error_of(b, cells)}
    rank = _rank_of(b, idx)
    out.update({f"top{k}": _top_k_from_rank(*rank, k) for k in ks})
    out["log_likelihood"] = _log_likelihood_of(b, idx, floor)
    if with_entropy:
        out["entropy"] = _entropy_of(b, scratch)
    return out


def _entropy_of(b: np.ndarray, scratch: np.ndarray | None = None) -> np.ndarray | float:
    flat = _flat(b)
    # log(max(p, tiny)) is log p for every p > 0 that is not subnormal, and 0 * log(tiny) = 0
    # for p = 0 without a NaN on the way; one pass less than a masked log.
    work = None
    if scratch is not None:
        if scratch.dtype != np.float64 or scratch.size < flat.size:
            raise ValueError(f"scratch must be float64 with at least {flat.size} entries, "
                             f"got {scratch.dtype} with {scratch.size}")
        work = scratch.reshape(-1)[: flat.size].reshape(flat.shape)
    log_b = np.maximum(flat, np.finfo(np.float64).tiny, out=work)
    np.log(log_b, out=log_b)
    h = -np.einsum("...i,...i->...", flat, log_b)
    return float(h) if np.ndim(h) == 0 else h


def entropy(belief: np.ndarray) -> np.ndarray | float:
    """Shannon entropy (nats) of the normalized belief."""
    return _entropy_of(_normalized(belief))
