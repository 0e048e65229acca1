"""Scoring a belief against the true cell (DESIGN §3, paper eq. 5).

* **cell error**: the expected position ``sum(center(cell) * Bel(cell))`` falls in some cell;
  the error is the L2 distance between that cell's (row, col) and the true cell's, in cells.
* **top-k**: the true cell is among the k most probable cells; probabilities within a
  relative :data:`TIE_RTOL` of each other are tied.
* **log-likelihood**: ``log Bel(true cell)``.

All functions take a single belief ``(H, W)`` or a batch ``(N, H, W)``.
"""

from __future__ import annotations

import functools

import numba as nb
import numpy as np

from .checks import check_int, check_real, real_array

__all__ = ["TIE_RTOL", "as_belief", "divided_by_sum", "expected_cell", "cell_error", "top_k", "log_likelihood",
           "entropy", "score", "scored_belief"]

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
    arr = _belief_array(belief, shape, name)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf; expected finite probabilities")
    if arr.min() < 0.0:
        raise ValueError(f"{name} has negative entries (min {arr.min():.3g}); probabilities must be >= 0")
    if arr.max() == 0.0:
        raise ValueError(f"{name} has no mass (all zero); expected a distribution over cells")
    return divided_by_sum(arr)


def _belief_array(belief: object, shape: tuple[int, int], name: str) -> np.ndarray:
    """``belief`` as float64 numbers of ``shape``, or the TypeError/ValueError that says so."""
    arr = real_array(belief, f"{name} must be a numeric array of shape {tuple(shape)}")
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have the map's shape {tuple(shape)} (rows, cols), got {arr.shape}")
    return arr


def scored_belief(belief: object, shape: tuple[int, int], true_cell: tuple[int, int], *,
                  name: str = "belief") -> tuple[np.ndarray, dict[str, float]]:
    """:func:`as_belief` and then :func:`score` (``cell_error``, ``top1``,
    ``log_likelihood``) against ``true_cell``, a cell known to be in the map, in one
    compiled pass (:func:`_score_in_place`): the env's step. The same normalized belief and
    the same numbers to the bit, for a quarter of the time (56 x 56, timeit on the AMD
    machine: 119 -> 28 us); a belief in another memory layout (Fortran order, a transposed
    view) is scored as its C-order copy, where ``as_belief`` sums it in memory order (the
    last bits can differ)."""
    arr = _belief_array(belief, shape, name)
    # a C-order copy, as divided_by_sum would have made, in the batch layout the kernel takes
    buf = np.array(arr, dtype=np.float64, order="C").reshape((1,) + arr.shape)
    try:
        scores = _score_in_place(buf, np.array([true_cell], dtype=np.int64))
    except ValueError:
        # the kernel's check refused it (before touching buf): as_belief's error names the fault
        as_belief(arr, shape, name=name)
        raise
    return buf[0], {k: float(v[0]) for k, v in scores.items()}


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

    One compiled pass per belief (:func:`_score_kernel`) computes every score in the order
    of the numpy expressions :func:`score` evaluates (:func:`_score_in_place_numpy`, kept as
    the reference), so the same numbers to the bit; numpy made ~12 passes over the batch with
    a temporary each, and a log of every cell. The check, the normalization, the cell error
    and the top-k use exact operations only (sums in numpy's pairwise order, division,
    comparisons), the same on any CPU. The logs are compiled only where
    :func:`compiled_log_is_numpys`; elsewhere (numpy's own SIMD log on AVX-512 CPUs) the
    log-likelihood and the entropy are numpy's expressions on the normalized buffer.
    Anything the kernel does not take (a bad belief, true cell, ``k`` or scratch) goes to the
    reference, which raises what it always raised."""
    if (not isinstance(belief, np.ndarray) or belief.dtype != np.float64 or belief.ndim != 3
            or not belief.flags.c_contiguous or not belief.flags.writeable):
        raise TypeError("_score_in_place takes a writeable C-contiguous float64 (N, H, W) array; "
                        "use score() for anything else")
    n, h, w = belief.shape
    tc = np.asarray(true_cell)
    try:
        top = tuple(top)    # read once: an iterator read by the checks below reached the reference empty
    except TypeError:
        pass                # not iterable: the reference's error
    try:
        floor = check_real("floor", floor, 0.0, 1.0)
        ks = np.array([_checked_k(k) for k in top], dtype=np.int64)
    except (TypeError, ValueError):
        ks = None
    if scratch is not None and with_entropy and not (
            isinstance(scratch, np.ndarray) and scratch.dtype == np.float64 and scratch.size >= belief.size):
        ks = None                                    # the reference's error about the scratch
    if (ks is None or tc.shape != (n, 2) or not np.issubdtype(tc.dtype, np.integer)
            or n * h * w == 0 or h * w > KERNEL_MAX_CELLS):
        # the reference raises the error it always raised (or scores an empty batch, or a map
        # whose sums numpy splits)
        return _score_in_place_numpy(belief, true_cell, floor, top=top, with_entropy=with_entropy,
                                     scratch=scratch)
    work = scratch.reshape(-1)[: h * w] if with_entropy and scratch is not None else None
    if work is None or not (work.flags.c_contiguous and work.flags.writeable):
        work = np.empty(h * w if with_entropy else 0)
    cells = np.ascontiguousarray(tc, dtype=np.int64)
    logs = compiled_log_is_numpys()
    out = np.empty((3 + len(ks), n))
    if _score_kernel(belief.reshape(n, h * w), h, w, cells, ks, floor, TIE_RTOL, logs, with_entropy, work, out):
        # a bad belief or true cell, found before the buffer was touched: the reference's message
        return _score_in_place_numpy(belief, true_cell, floor, top=top, with_entropy=with_entropy,
                                     scratch=scratch)
    scores = {"cell_error": out[0]}
    scores.update({f"top{k}": out[3 + j] for j, k in enumerate(ks.tolist())})
    if logs:
        scores["log_likelihood"] = out[1]
        if with_entropy:
            scores["entropy"] = out[2]
    else:            # numpy's own logs, on the normalized buffer
        scores["log_likelihood"] = _log_likelihood_of(belief, cells[:, 0] * w + cells[:, 1], floor)
        if with_entropy:
            scores["entropy"] = _entropy_of(belief, scratch)
    return scores


#: Largest map (cells) the compiled scoring takes: numpy sums a longer run in pieces of its
#: buffer size (8192), whose order changed between versions (1.24 split a sum of 40,000
#: where 2.4 did not), so only a sum of at most 8192 is the same pairwise sum in all of them.
KERNEL_MAX_CELLS = 8192


@functools.lru_cache(maxsize=None)
def compiled_log_is_numpys() -> bool:
    """Whether :func:`_score_kernel`'s compiled logs (numba calls libm's ``log``) give the
    log-likelihood and entropy of numpy's expressions to the bit on this machine. Numpy
    calls libm's too, except where it has its own SIMD code (AVX-512 CPUs), whose last bits
    differ; there the harness takes numpy's logs.

    Probed through the kernel itself, so through the very code that scores (a separate loop
    could be vectorized with another log): 20,003 beliefs of two cells, ``(v, 1)`` for ``v``
    spread over every binade from the smallest subnormal to 1 (normalized beliefs lie in
    [0, 1]), their log-likelihoods and entropies against the numpy reference's."""
    rng = np.random.default_rng(0)
    v = np.concatenate([10.0 ** rng.uniform(-323.0, 0.0, 10_000), rng.random(10_000),
                        [np.finfo(np.float64).tiny, 0.5, 1e-12]])
    beliefs = np.stack([v, np.ones_like(v)], axis=1)              # (n, 2): one map row of two cells
    cells = np.zeros((v.size, 2), dtype=np.int64)
    out = np.empty((4, v.size))
    if _score_kernel(beliefs.copy(), 1, 2, cells, np.ones(1, dtype=np.int64), 0.0, TIE_RTOL, True, True,
                     np.empty(2), out):
        return False
    ref = _score_in_place_numpy(beliefs.reshape(-1, 1, 2).copy(), cells, 0.0, with_entropy=True)
    return bool(np.array_equal(out[1].view(np.int64), ref["log_likelihood"].view(np.int64))
                and np.array_equal(out[2].view(np.int64), ref["entropy"].view(np.int64)))


@nb.njit(cache=True, nogil=True)
def _pairwise_block(a: np.ndarray, start: int, n: int) -> float:
    """numpy's pairwise sum of ``a[start:start + n]`` for ``n <= 128``, a leaf of
    :func:`_pairwise_sum`: below 8 entries one by one from -0.0, else eight accumulators
    combined as a tree, then the rest one by one."""
    if n < 8:
        res = -0.0
        for i in range(start, start + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = start + 8
    stop = start + n - n % 8
    while i < stop:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < start + n:
        res += a[i]
        i += 1
    return res


@nb.njit(cache=True, nogil=True)
def _pairwise_sum(a: np.ndarray, start: int, n: int, frames: np.ndarray, partial: np.ndarray) -> float:
    """numpy's pairwise summation of ``a[start:start + n]`` (contiguous float64; numpy's
    ``loops_utils.h.src``): up to 128 entries :func:`_pairwise_block`, above that the sum of
    the two halves' sums, split at a multiple of 8. A reduction ``x.sum(axis=...)`` over a
    contiguous run is ``0.0 + _pairwise_sum(...)`` (numpy starts it at the identity).

    numpy's recursion, run with an explicit stack (``frames`` int64 ``(64, 3)``: start,
    length, state; ``partial`` float64 ``(64,)``: a left half's sum; 64 levels halve any
    array to 128): numba's cache loads a recursive function's callers broken (a segfault)."""
    if n <= 128:
        return _pairwise_block(a, start, n)
    depth = 0
    frames[0, 0] = start
    frames[0, 1] = n
    frames[0, 2] = 0
    while True:
        s, k = frames[depth, 0], frames[depth, 1]
        if k > 128:                                   # split: the left half first
            k2 = k // 2
            k2 -= k2 % 8
            frames[depth, 2] = 1
            depth += 1
            frames[depth, 0] = s
            frames[depth, 1] = k2
            frames[depth, 2] = 0
            continue
        value = _pairwise_block(a, s, k)
        while True:                                   # hand the sum up
            if depth == 0:
                return value
            depth -= 1
            if frames[depth, 2] == 1:                 # a left half: keep it, sum the right one
                partial[depth] = value
                frames[depth, 2] = 2
                k2 = frames[depth, 1] // 2
                k2 -= k2 % 8
                frames[depth + 1, 0] = frames[depth, 0] + k2
                frames[depth + 1, 1] = frames[depth, 1] - k2
                frames[depth + 1, 2] = 0
                depth += 1
                break
            value = partial[depth] + value            # a right half: left + right


@nb.njit(cache=True, nogil=True)
def _score_kernel(rows: np.ndarray, h: int, w: int, cells: np.ndarray, ks: np.ndarray, floor: float,
                  rtol: float, logs: bool, with_entropy: bool, work: np.ndarray, out: np.ndarray) -> int:
    """The scores of :func:`_score_in_place` for ``rows`` ``(n, h * w)``, normalized in place,
    into ``out``: row 0 cell error, 1 log-likelihood, 2 entropy, ``3 + j`` top-``ks[j]``
    (``work``: at least ``h * w`` float64 when ``with_entropy``).
    Returns 1 (a bad belief) or 2 (a true cell outside the map) before touching ``rows``, else 0.

    Each score is computed in the order numpy evaluates the expression it replaces
    (``_score_in_place_numpy``), so to the same bits:

    * check: :func:`_bad_beliefs`; sum: ``b.sum(axis=(-2, -1))``, a pairwise sum of the row;
      where any row's sum is not finite or below ``tiny``, every row is divided by its peak
      first, as :func:`divided_by_sum` does the whole batch;
    * ``b.sum(axis=-1)``: a pairwise sum per map row; ``b.sum(axis=-2)``: each column
      summed down the rows one by one, from 0.0 (one column, W = 1: numpy iterates it as a
      row, a pairwise sum); ``(sums * (arange + 0.5)).sum(axis=-1)``: pairwise;
    * top-k: :func:`_rank_kernel`, then ``clip((k - greater) / equal, 0, 1)``;
    * with ``logs`` (:func:`compiled_log_is_numpys`), else rows 1 and 2 are left unset:
      log-likelihood ``log(max(p, floor))``; entropy ``-(p * log(max(p, tiny))).sum(-1)``,
      the products summed pairwise.
    """
    n, m = rows.shape
    tiny = np.finfo(np.float64).tiny
    if _bad_beliefs(rows).any():
        return 1
    for i in range(n):
        if not (0 <= cells[i, 0] < h and 0 <= cells[i, 1] < w):
            return 2
    frames = np.empty((64, 3), dtype=np.int64)
    partial = np.empty(64)
    totals = np.empty(n)
    peak_first = False
    for i in range(n):
        t = 0.0 + _pairwise_sum(rows[i], 0, m, frames, partial)
        totals[i] = t
        if not (np.isfinite(t) and t >= tiny):
            peak_first = True
    for i in range(n):
        row = rows[i]
        if peak_first:
            peak = row.max()
            for j in range(m):
                row[j] = row[j] / peak
            totals[i] = 0.0 + _pairwise_sum(row, 0, m, frames, partial)
        t = totals[i]
        for j in range(m):
            row[j] = row[j] / t

    index = np.empty(1, dtype=np.int64)
    row_sums = np.empty(h)
    col_sums = np.empty(w)
    weighted = np.empty(max(h, w))
    log_tiny = np.log(tiny)
    for i in range(n):
        p = rows[i]
        # cell error: (b.sum(-1) * (arange(h) + .5)).sum(-1), (b.sum(-2) * (arange(w) + .5)).sum(-1)
        for r in range(h):
            row_sums[r] = 0.0 + _pairwise_sum(p, r * w, w, frames, partial)
        if w == 1:
            col_sums[0] = 0.0 + _pairwise_sum(p, 0, h, frames, partial)
        else:
            col_sums[:] = 0.0
            for r in range(h):
                for c in range(w):
                    col_sums[c] = col_sums[c] + p[r * w + c]
        for r in range(h):
            weighted[r] = row_sums[r] * (r + 0.5)
        er = 0.0 + _pairwise_sum(weighted, 0, h, frames, partial)
        for c in range(w):
            weighted[c] = col_sums[c] * (c + 0.5)
        ec = 0.0 + _pairwise_sum(weighted, 0, w, frames, partial)
        dr = np.int64(np.floor(er)) - cells[i, 0]
        dc = np.int64(np.floor(ec)) - cells[i, 1]
        out[0, i] = np.sqrt(np.float64(dr * dr + dc * dc))
        # top-k (one belief's rank, as _rank_of takes it) and log-likelihood
        t = cells[i, 0] * w + cells[i, 1]
        index[0] = t
        greater, equal = _rank_kernel(rows[i:i + 1], index, rtol)
        for q in range(ks.size):
            out[3 + q, i] = min(max(np.float64(ks[q] - greater[0]) / np.float64(equal[0]), 0.0), 1.0)
        p_true = p[t]
        if not logs:
            continue
        out[1, i] = np.log(max(p_true, floor))
        if not with_entropy:
            continue
        # p log(max(p, tiny)) per cell, then numpy's pairwise sum; the log of a value equal
        # to the previous cell's is that log (a belief's background is often one value over
        # long runs), and of p < tiny (zeros) log(tiny): the same function of the same value.
        # (Written as one if/elif/else: with the log in a nested if, LLVM computed it for
        # every cell and selected, 22 instead of 11 us for a uniform 56x56 belief.)
        prev = 0.0
        prev_log = log_tiny
        for j in range(m):
            v = p[j]
            if v < tiny:
                work[j] = v * log_tiny
            elif v == prev:
                work[j] = v * prev_log
            else:
                prev = v
                prev_log = np.log(v)
                work[j] = v * prev_log
        out[2, i] = -(0.0 + _pairwise_sum(work, 0, m, frames, partial))
    return 0


def _score_in_place_numpy(belief: np.ndarray, true_cell: np.ndarray, floor: float = 0.0, *,
                          top: tuple[int, ...] = (1,), with_entropy: bool = False,
                          scratch: np.ndarray | None = None) -> dict[str, np.ndarray | float]:
    """:func:`_score_in_place` in numpy, the reference its kernel is checked against (and
    the path of what the kernel does not take): checked, normalized in place with
    :func:`divided_by_sum`, scored by :func:`_scores`."""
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
    terms = np.maximum(flat, np.finfo(np.float64).tiny, out=work)
    np.log(terms, out=terms)
    np.multiply(flat, terms, out=terms)
    # numpy's pairwise sum along each belief, the same whatever the batch: einsum summed a
    # batch of one belief of more than 8192 cells in blocks of 8192, and in SIMD lanes that
    # depend on numpy's build
    h = -terms.sum(axis=-1)
    return float(h) if np.ndim(h) == 0 else h


def entropy(belief: np.ndarray) -> np.ndarray | float:
    """Shannon entropy (nats) of the normalized belief."""
    return _entropy_of(_normalized(belief))
