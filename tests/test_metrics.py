"""Belief scores: paper eq. 5 cell error, top-k with ties, log-likelihood, entropy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from beliefloc_gym import OccupancyMap
from beliefloc_gym import metrics
from beliefloc_gym.metrics import as_belief, cell_error, entropy, expected_cell, log_likelihood, top_k


class TestCellError:
    def test_hand_computed_3x3(self):
        # Cell centres in (row, col) units are at r + 0.5, c + 0.5.
        b = np.array([[0.5, 0.0, 0.0],
                      [0.0, 0.0, 0.0],
                      [0.0, 0.0, 0.5]])
        # expected (row, col) = 0.5 * (0.5, 0.5) + 0.5 * (2.5, 2.5) = (1.5, 1.5) -> cell (1, 1)
        assert tuple(expected_cell(b)) == (1, 1)
        assert cell_error(b, (0, 0)) == pytest.approx(math.sqrt(2))
        assert cell_error(b, (1, 1)) == 0.0
        assert cell_error(b, (2, 0)) == pytest.approx(math.sqrt(2))

        b = np.array([[0.0, 0.0, 0.0],
                      [0.0, 0.0, 0.0],
                      [0.6, 0.4, 0.0]])
        # row = 2.5; col = 0.6 * 0.5 + 0.4 * 1.5 = 0.9 -> cell (2, 0)
        assert tuple(expected_cell(b)) == (2, 0)
        assert cell_error(b, (0, 2)) == pytest.approx(math.sqrt(8))
        assert cell_error(b, (2, 1)) == pytest.approx(1.0)

        b = np.array([[0.1, 0.2, 0.1],
                      [0.0, 0.3, 0.0],
                      [0.0, 0.0, 0.3]])
        # row = 0.4 * 0.5 + 0.3 * 1.5 + 0.3 * 2.5 = 1.4 -> 1; col = 0.1*.5 + 0.5*1.5 + 0.4*2.5 = 1.8 -> 1
        assert tuple(expected_cell(b)) == (1, 1)
        assert cell_error(b, (2, 2)) == pytest.approx(math.sqrt(2))
        assert cell_error(b * 10, (2, 2)) == pytest.approx(math.sqrt(2))  # unnormalized is fine

    def test_matches_world_coordinates(self, rng):
        """Eq. 5 as written: expected world position from cell centres, its cell, L2 in cells."""
        m = OccupancyMap(np.zeros((7, 11)), cell_size=0.37, origin=(-3.0, 12.5))
        centers = m.cell_centers()
        for _ in range(200):
            b = rng.random(m.shape) ** 6
            b /= b.sum()
            truth = (int(rng.integers(7)), int(rng.integers(11)))
            ex, ey = (centers * b[..., None]).sum(axis=(0, 1))
            r, c = m.cell_of(ex, ey)
            assert tuple(expected_cell(b)) == (r, c)
            assert cell_error(b, truth) == pytest.approx(math.hypot(r - truth[0], c - truth[1]))


class TestTopK:
    def test_strict_argmax(self):
        b = np.array([[0.1, 0.6], [0.2, 0.1]])
        assert top_k(b, (0, 1), 1) == 1.0
        assert top_k(b, (1, 0), 1) == 0.0
        assert top_k(b, (1, 0), 2) == 1.0
        assert top_k(b, (0, 0), 2) == 0.0
        # (0, 0) ties with (1, 1) for third place: one of the two fits in k = 3
        assert top_k(b, (0, 0), 3) == pytest.approx(0.5)
        assert top_k(b, (0, 0), 4) == 1.0

    @pytest.mark.parametrize("n", [1, 2, 5, 12])
    def test_uniform_over_n_cells_scores_one_over_n(self, n, rng):
        b = np.zeros((4, 6))
        cells = rng.choice(24, size=n, replace=False)
        b.flat[cells] = 1.0 / n
        inside = divmod(int(cells[0]), 6)
        assert top_k(b, inside, 1) == pytest.approx(1.0 / n)
        assert top_k(b, inside, 2) == pytest.approx(min(1.0, 2.0 / n))
        assert top_k(b, inside, n) == 1.0
        if n < 24:
            outside = divmod(int(np.setdiff1d(np.arange(24), cells)[0]), 6)
            assert top_k(b, outside, 1) == 0.0

    def test_uniform_everywhere(self):
        assert top_k(np.ones((3, 3)), (1, 2), 1) == pytest.approx(1 / 9)

    def test_bad_k(self):
        with pytest.raises(ValueError, match="k"):
            top_k(np.ones((2, 2)), (0, 0), 0)

    @pytest.mark.parametrize("ulps", [1, 4, 1000])
    def test_rounding_noise_is_a_tie(self, ulps):
        # Two twins of a symmetric map, computed along different paths: a few ulps apart.
        p = 0.3
        q = p + ulps * np.spacing(p)
        b = np.array([[p, q], [0.2, 0.2]])
        for truth in ((0, 0), (0, 1)):
            assert top_k(b, truth, 1) == 0.5

    def test_float32_noise_is_a_tie_but_evidence_is_not(self):
        p = 0.25
        noisy = float(np.float32(p) + 3 * np.spacing(np.float32(p)))   # 3 float32 ulps
        assert top_k(np.array([[p, noisy], [0.1, 0.1]]), (0, 0), 1) == 0.5
        # A likelihood ratio of 1 + 1e-5 is evidence, however small.
        b = np.array([[p, p * (1 + 1e-5)], [0.1, 0.1]])
        assert top_k(b, (0, 1), 1) == 1.0 and top_k(b, (0, 0), 1) == 0.0
        assert top_k(b, (0, 0), 2) == 1.0

    def test_against_reference(self, rng):
        """Slow reference: rank the true cell against every other cell by the tie rule."""
        def reference(b, truth, k):
            p = b[truth]
            greater = sum(1 for q in b.flat if q > p * (1 + metrics.TIE_RTOL))
            tied = sum(1 for q in b.flat if abs(q - p) <= metrics.TIE_RTOL * p)
            return min(max((k - greater) / tied, 0.0), 1.0)

        for _ in range(200):
            # Few distinct levels, each jittered by rounding-sized or evidence-sized noise.
            levels = rng.choice([0.0, 0.1, 0.2, 0.7], size=(3, 4))
            jitter = rng.choice([0.0, 1e-15, 1e-9, 1e-5], size=(3, 4)) * rng.standard_normal((3, 4))
            b = levels * (1 + jitter)
            truth = (int(rng.integers(3)), int(rng.integers(4)))
            for k in (1, 2, 5):
                assert top_k(b, truth, k) == pytest.approx(reference(b, truth, k), abs=1e-15)

    def test_agrees_with_score_on_near_ties(self, rng):
        # Twin pairs an ulp apart. Under exact equality the ulp decided 89 % of them, and
        # score(), which ranks the normalized belief (division moves values by an ulp),
        # disagreed with top_k on the raw one in 0.03 % (seed 0, 20,000 cases).
        from beliefloc_gym.metrics import score

        base = rng.random((2000, 3, 3)) * 1e-3
        base[:, 0, 0] = base[:, 2, 2] = 0.5
        beliefs = base * (1 + 4e-16 * rng.standard_normal(base.shape))
        cells = np.zeros((2000, 2), dtype=np.int64)
        np.testing.assert_array_equal(score(beliefs, cells)["top1"], top_k(beliefs, cells, 1))
        np.testing.assert_array_equal(top_k(beliefs, cells, 1), 0.5)

    def test_huge_probabilities_do_not_overflow(self):
        big = np.finfo(np.float64).max
        b = np.array([[big, big], [1.0, 0.0]])
        with np.errstate(all="raise"):
            assert top_k(b, (0, 0), 1) == 0.5


class TestLogLikelihoodAndEntropy:
    def test_log_likelihood(self):
        b = np.array([[2.0, 1.0], [1.0, 0.0]])  # normalized: 0.5, 0.25, 0.25, 0
        assert log_likelihood(b, (0, 0)) == pytest.approx(math.log(0.5))
        assert log_likelihood(b, (1, 0)) == pytest.approx(math.log(0.25))
        assert log_likelihood(b, (1, 1)) == -math.inf
        assert log_likelihood(b, (1, 1), floor=1e-6) == pytest.approx(math.log(1e-6))
        assert log_likelihood(b, (0, 0), floor=1e-6) == pytest.approx(math.log(0.5))

    def test_entropy(self):
        assert entropy(np.ones((3, 4))) == pytest.approx(math.log(12))
        assert entropy(np.array([[0.0, 1.0, 0.0]])) == 0.0
        b = np.array([[0.5, 0.25], [0.25, 0.0]])
        assert entropy(b) == pytest.approx(-(0.5 * math.log(0.5) + 2 * 0.25 * math.log(0.25)))
        assert entropy(b * 4) == pytest.approx(entropy(b))
        assert np.isfinite(entropy(b))

    def test_entropy_matches_a_loop_over_cells(self, rng):
        # Slow reference straight from H = -sum_c p_c log p_c over the cells with p_c > 0.
        beliefs = rng.random((30, 6, 9)) ** 4
        beliefs[rng.random(beliefs.shape) < 0.5] = 0.0
        beliefs[:, 2, 2] += 1e-300                     # subnormal-scale mass: no NaN, no -inf
        beliefs[7] = 0.0
        beliefs[7, 1, 1] = 3.0                         # one-hot: exactly 0
        want = []
        for b in beliefs:
            p = b / b.sum()
            want.append(-sum(float(p[r, c]) * math.log(p[r, c])
                             for r in range(p.shape[0]) for c in range(p.shape[1]) if p[r, c] > 0))
        got = entropy(beliefs)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        assert got[7] == 0.0


class TestBatched:
    def test_batched_equals_single(self, rng):
        n, h, w = 40, 5, 7
        beliefs = rng.random((n, h, w)) ** 5
        beliefs[rng.random((n, h, w)) < 0.4] = 0.0
        beliefs[:, 0, 0] += 1e-3  # keep some mass everywhere in the batch
        beliefs[3] = 1.0          # all-tied belief
        beliefs[4] = 0.0
        beliefs[4, 2, 3] = 1.0    # one-hot
        truth = np.column_stack([rng.integers(0, h, n), rng.integers(0, w, n)])
        truth[4] = (2, 3)
        for fn in (lambda b, t: cell_error(b, t), lambda b, t: top_k(b, t, 1),
                   lambda b, t: top_k(b, t, 3), lambda b, t: log_likelihood(b, t, 1e-9)):
            batch = fn(beliefs, truth)
            assert np.shape(batch) == (n,)
            single = [fn(beliefs[i], tuple(truth[i])) for i in range(n)]
            np.testing.assert_allclose(batch, single, rtol=1e-12, atol=0)
        np.testing.assert_array_equal(expected_cell(beliefs), [expected_cell(b) for b in beliefs])
        np.testing.assert_allclose(entropy(beliefs), [entropy(b) for b in beliefs], rtol=1e-12)
        assert top_k(beliefs, truth, 1)[4] == 1.0 and cell_error(beliefs, truth)[4] == 0.0


class TestAsBelief:
    def test_normalizes(self):
        b = as_belief([[1, 3], [0, 0]], (2, 2))
        assert b.dtype == np.float64
        np.testing.assert_allclose(b, [[0.25, 0.75], [0, 0]])

    @pytest.mark.parametrize("scale", [1e308, 1e-320])
    def test_finite_belief_whose_sum_overflows_or_underflows_is_scored(self, scale):
        raw = np.array([[1.0, 1.0], [1.0, 0.5]]) * scale
        expected = np.array([[1.0, 1.0], [1.0, 0.5]]) / 3.5
        np.testing.assert_allclose(as_belief(raw, (2, 2)), expected, rtol=1e-12)
        assert log_likelihood(raw, (1, 1)) == pytest.approx(math.log(0.5 / 3.5))
        assert entropy(raw) == pytest.approx(entropy(expected))
        assert tuple(expected_cell(raw)) == (0, 0)
        assert cell_error(np.stack([raw, raw]), [(0, 0), (1, 1)]) == pytest.approx([0.0, math.sqrt(2)])

    @pytest.mark.parametrize("bad, exc, match", [
        (np.ones((2, 3)), ValueError, "shape"),
        (np.ones(4), ValueError, "shape"),
        (np.array([[1.0, -0.1], [0.0, 0.0]]), ValueError, "negative"),
        (np.array([[1.0, np.nan], [0.0, 0.0]]), ValueError, "NaN"),
        (np.array([[1.0, np.inf], [0.0, 0.0]]), ValueError, "inf"),
        (np.array([[np.inf, -np.inf], [0.0, 0.0]]), ValueError, "NaN"),
        (np.zeros((2, 2)), ValueError, "no mass"),
        ("flat", TypeError, "numeric"),
    ])
    def test_rejects(self, bad, exc, match):
        with pytest.raises(exc, match=match):
            as_belief(bad, (2, 2))


class TestMetricInputs:
    """The metric kernels refuse what they cannot score instead of returning a number."""

    B = np.zeros((3, 4))

    @pytest.mark.parametrize("cell", [(0, 4), (1, -4), (5, 0), (-1, 0)])
    def test_true_cell_outside_the_map(self, cell):
        b = self.B.copy()
        b[1, 0] = 1.0
        for f in (cell_error, top_k, log_likelihood):
            with pytest.raises(ValueError, match="outside the 3x4 map"):
                f(b, cell)

    @pytest.mark.parametrize("fill", [0.0, np.nan, np.inf, -1.0])
    def test_belief_without_a_distribution(self, fill):
        b = np.full((3, 4), fill)
        for f in (cell_error, top_k, log_likelihood):
            with pytest.raises(ValueError, match="NaN/inf, negative entries or no mass"):
                f(b, (0, 0))
        with pytest.raises(ValueError, match=r"batch index \[1\]"):
            cell_error(np.stack([np.ones((3, 4)), b]), np.zeros((2, 2), dtype=np.int64))

    def test_true_cell_must_be_integer_and_k_an_integer(self):
        b = np.ones((3, 4))
        with pytest.raises(ValueError, match="integer"):
            top_k(b, (0.5, 1.0))
        with pytest.raises(ValueError, match="k must be an integer"):
            top_k(b, (0, 0), k=1.5)


def test_score_is_the_three_metrics_at_once():
    from beliefloc_gym.metrics import score

    rng = np.random.default_rng(3)
    beliefs = rng.random((6, 5, 7))
    cells = rng.integers(0, 5, (6, 2))
    cells[:, 1] = rng.integers(0, 7, 6)
    got = score(beliefs, cells, floor=1e-12)
    np.testing.assert_array_equal(got["cell_error"], cell_error(beliefs, cells))
    np.testing.assert_array_equal(got["top1"], top_k(beliefs, cells, 1))
    np.testing.assert_array_equal(got["log_likelihood"], log_likelihood(beliefs, cells, floor=1e-12))
    every = score(beliefs, cells, floor=1e-12, top=(1, 3, 5), with_entropy=True)
    assert list(every) == ["cell_error", "top1", "top3", "top5", "log_likelihood", "entropy"]
    for k in (1, 3, 5):
        np.testing.assert_array_equal(every[f"top{k}"], top_k(beliefs, cells, k))
    np.testing.assert_array_equal(every["entropy"], entropy(beliefs))
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="k must be"):
            score(beliefs, cells, top=(1, bad))
    one = as_belief(beliefs[0], (5, 7))
    fast = score(one, tuple(cells[0]), checked=True)
    assert fast == score(beliefs[0], tuple(cells[0]))
    with pytest.raises(ValueError, match="outside"):
        score(beliefs[0], (9, 9))


@pytest.mark.parametrize("floor", [2.0, -0.1, float("nan")])
def test_log_likelihood_floor_is_a_probability(floor):
    # floor=2 gave a positive log-likelihood, nan a NaN
    b = np.ones((3, 3))
    with pytest.raises(ValueError, match="floor"):
        log_likelihood(b, (1, 1), floor=floor)
    with pytest.raises(ValueError, match="floor"):
        metrics.score(b, (1, 1), floor=floor)


def test_a_pipe_in_a_label_stays_in_its_cell():
    from beliefloc_gym.evaluation.report import markdown_table

    row = markdown_table({"a|b": {"mean_cell_error": 1.0}}).splitlines()[-1]
    assert row == "| `a\\|b` | 1.000 |"


def test_belief_check_kernel_matches_a_loop(rng):
    """The compiled one-pass check against the rule read straight off: a belief is refused
    when an entry is NaN, inf or negative, or when every entry is 0."""
    beliefs = rng.random((400, 3, 4))
    beliefs[rng.random(beliefs.shape) < 0.4] = 0.0
    for value in (np.nan, np.inf, -np.inf, -1e-300, -0.0, 0.0, 1e308):
        where = rng.random(beliefs.shape) < 0.01
        beliefs[where] = value
    beliefs[:20] = 0.0
    beliefs[20:25] = -0.0                          # -0.0 is not negative: no mass, refused as such
    beliefs[25, 0, 0] = 5e-324                     # the smallest subnormal is mass

    def bad(b):
        entries = [float(v) for v in b.flat]
        return any(math.isnan(v) or math.isinf(v) or v < 0 for v in entries) or all(v == 0 for v in entries)

    want = np.array([bad(b) for b in beliefs])
    np.testing.assert_array_equal(metrics._bad_beliefs(metrics._rows(beliefs)), want)
    assert 50 < want.sum() < 350 and not want[25]
    for i in range(len(beliefs)):
        if want[i]:
            with pytest.raises(ValueError, match="NaN/inf, negative entries or no mass"):
                metrics.score(beliefs[i], (0, 0))
        else:
            metrics.score(beliefs[i], (0, 0))


def test_scores_of_any_layout_and_batch_shape_equal_one_by_one(rng):
    # The kernels read C-contiguous (n, H * W) rows: a transposed, sliced or float32 batch,
    # or one of shape (a, b, H, W), must be copied into that layout, not misread.
    beliefs = rng.random((2, 3, 56, 56)) ** 6
    beliefs[..., 10:20, :] = 0.0
    cells = rng.integers(0, 56, (2, 3, 2))
    cells[0, 0] = (15, 3)                          # a zero-mass true cell
    one_by_one = [[metrics.score(beliefs[i, j], cells[i, j], top=(1, 5), with_entropy=True)
                   for j in range(3)] for i in range(2)]
    layouts = {"as is": beliefs, "float32": beliefs.astype(np.float32),
               "transposed twice": np.ascontiguousarray(beliefs.transpose(0, 1, 3, 2)).transpose(0, 1, 3, 2),
               "strided": np.repeat(beliefs, 2, axis=-1)[..., ::2]}
    for name, batch in layouts.items():
        got = metrics.score(batch, cells, top=(1, 5), with_entropy=True)
        for key, values in got.items():
            assert values.shape == (2, 3), (name, key)
            for i in range(2):
                for j in range(3):
                    want = metrics.score(batch[i, j], cells[i, j], top=(1, 5), with_entropy=True)[key]
                    assert values[i, j] == want, (name, key, i, j)
                    if name == "float32":
                        continue
                    # every layout is scored in C order: the same bits (a strided view was
                    # normalized in memory order, 1 ulp off in 45 of 300 seeds' log-likelihoods)
                    assert want == one_by_one[i][j][key], (name, key)


def test_empty_batch_gives_empty_scores():
    from beliefloc_gym.metrics import score

    b, cells = np.ones((0, 3, 4)), np.zeros((0, 2), dtype=np.int64)
    for got in (cell_error(b, cells), top_k(b, cells, 1), log_likelihood(b, cells), entropy(b),
                *score(b, cells).values()):
        assert got.shape == (0,)
    assert expected_cell(b).shape == (0, 2)


def test_score_in_place_equals_score_to_the_bit_and_normalizes_its_buffer(rng):
    """The harness' path: the same scores as :func:`score` (with and without a scratch
    buffer), the buffer left normalized; sums that overflow or are subnormal take the
    peak-first division in place too."""
    beliefs = rng.random((7, 56, 56)) ** 6
    beliefs[:, 10:20, :] = 0.0
    beliefs[1] *= 1e307                              # the sum overflows
    beliefs[2] *= 1e-310                             # the sum is subnormal
    cells = rng.integers(0, 56, (7, 2))
    cells[0] = (15, 3)                               # a zero-mass true cell
    want = metrics.score(beliefs, cells, floor=1e-12, top=(1, 5), with_entropy=True)
    for scratch in (None, np.full(8 * 56 * 56, np.nan)):        # a larger, dirty scratch
        buf = beliefs.copy()
        got = metrics._score_in_place(buf, cells, floor=1e-12, top=(1, 5), with_entropy=True, scratch=scratch)
        assert list(got) == list(want)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
        np.testing.assert_array_equal(buf, metrics._normalized(beliefs))
        np.testing.assert_allclose(buf.sum(axis=(1, 2)), 1.0, rtol=1e-12)


def test_score_in_place_refuses_what_it_cannot_normalize_in_place(rng):
    b = rng.random((3, 4, 5))
    cells = np.zeros((3, 2), dtype=np.int64)
    readonly = b.copy()
    readonly.flags.writeable = False
    for bad in (b.astype(np.float32), b[:, :, ::2], b[0], readonly, b.tolist()):
        with pytest.raises(TypeError, match="writeable C-contiguous float64"):
            metrics._score_in_place(bad, cells[: len(bad)] if np.ndim(bad) == 3 else cells[0])
    nan = b.copy()
    nan[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match=r"batch index \[1\]"):
        metrics._score_in_place(nan, cells)
    with pytest.raises(ValueError, match="scratch must be float64 with at least 60"):
        metrics._score_in_place(b.copy(), cells, with_entropy=True, scratch=np.empty(59))


def test_a_mean_on_a_cell_edge_gets_the_same_cell_whatever_the_batch(rng):
    """Beliefs mirror-symmetric about the edge between rows 5 and 6 (expected row 6.0 in
    exact arithmetic) fall in a cell decided by rounding; it must be the same rounding one by
    one and in any chunk (BLAS's gemv and dot summed in different orders: 21-24 of 200
    changed cell between chunk sizes)."""
    half = rng.random((200, 6, 12)) ** 3
    bel = np.concatenate([half, half[:, ::-1]], axis=1)
    bel /= bel.sum(axis=(1, 2), keepdims=True)
    single = np.array([metrics.expected_cell(b) for b in bel])
    for n in (2, 3, 5, 8, 37, 200):
        chunked = np.concatenate([metrics.expected_cell(bel[i:i + n]) for i in range(0, 200, n)])
        np.testing.assert_array_equal(chunked, single, err_msg=f"chunks of {n}")


@pytest.mark.parametrize("seed", range(12))
def test_a_transposed_layout_scores_to_the_bit(seed):
    # normalized in memory order, 45 of 300 such draws had a log-likelihood 1 ulp apart
    rng = np.random.default_rng(seed)
    beliefs = rng.random((6, 56, 56)) ** 6
    beliefs[:, 10:20, :] = 0.0
    cells = rng.integers(0, 56, (6, 2))
    transposed = np.ascontiguousarray(beliefs.transpose(0, 2, 1)).transpose(0, 2, 1)
    want = metrics.score(beliefs, cells, top=(1, 5), with_entropy=True)
    got = metrics.score(transposed, cells, top=(1, 5), with_entropy=True)
    for key in want:
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def test_pairwise_sum_is_numpys_to_the_bit(rng):
    """The compiled pairwise sum the scoring kernel takes numpy's sums with, against numpy:
    lengths around the 8-entry unroll and the 128-entry block, long ones (recursion),
    signed zeros (numpy's reduction starts at 0.0, its block sum below 8 at -0.0)."""
    frames, partial = np.empty((64, 3), dtype=np.int64), np.empty(64)
    # (up to metrics.KERNEL_MAX_CELLS: numpy sums longer runs in pieces of its buffer size,
    # differently in 1.24 and 2.4)
    for n in [0, 1, 2, 7, 8, 9, 15, 16, 17, 127, 128, 129, 130, 255, 256, 257, 1000, 3136, 8191, 8192]:
        x = rng.random(n) ** 8 * 10.0 ** rng.integers(-5, 5, n)
        got = 0.0 + metrics._pairwise_sum(x, 0, n, frames, partial)
        assert got.hex() == np.sum(x).hex(), n
        y = np.concatenate([rng.random(3), x])
        assert (0.0 + metrics._pairwise_sum(y, 3, n, frames, partial)).hex() == np.sum(x).hex(), n
    for zeros in (np.full(5, -0.0), np.full(20, -0.0)):
        assert (0.0 + metrics._pairwise_sum(zeros, 0, zeros.size, frames, partial)).hex() == np.sum(zeros).hex()


@pytest.fixture(params=["compiled", "numpy"])
def logs(request, monkeypatch) -> str:
    """The scoring kernel's two ways to take logs: compiled (where
    :func:`metrics.compiled_log_is_numpys`), and numpy's (the path of CPUs where they are not)."""
    if request.param == "compiled" and not metrics.compiled_log_is_numpys():
        pytest.skip("numpy's float64 log is not libm's on this CPU: the harness takes numpy's logs")
    if request.param == "numpy":
        monkeypatch.setattr(metrics, "compiled_log_is_numpys", lambda: False)
    return request.param


@pytest.mark.parametrize("seed", range(4))
def test_score_kernel_equals_the_numpy_reference_to_the_bit(seed, logs):
    """The harness' compiled scoring (:func:`metrics._score_in_place`) against the numpy
    expressions it replaces (``_score_in_place_numpy``, the former implementation), every
    score and the normalized buffer to the bit: map shapes with one row or column, beliefs
    with zeros and -0.0, runs of one value (the log the kernel reuses), ties, one-hot, a
    zero-mass true cell, sums that overflow or are subnormal (the whole batch divided by its
    peak first), floors 0, 1e-12 and 0.5, k past the number of cells. With compiled logs
    where they are numpy's, and with numpy's logs (the path of CPUs where they are not)."""
    rng = np.random.default_rng(seed)
    for trial in range(150):
        h, w = (int(v) for v in rng.integers(1, 30 if trial % 10 else 90, 2))
        n = int(rng.integers(1, 6))
        b = rng.random((n, h, w)) ** rng.integers(1, 12)
        b[rng.random(b.shape) < rng.random()] = 0.0
        if trial % 5 == 0:
            b[rng.random(b.shape) < 0.3] = -0.0
        if trial % 9 == 0:
            b[:, : max(1, h // 2)] = 0.3
        b[:, 0, 0] += 1e-3
        if trial % 11 == 0:
            b[0] = 0.0
            b[0, h // 2, w // 2] = 2.0
        if trial % 13 == 0:
            b[0] = b[0] / b[0].max() * 1.5e308
        if trial % 17 == 0:
            b[-1] *= 1e-310
        cells = np.column_stack([rng.integers(0, h, n), rng.integers(0, w, n)])
        floor = (0.0, 1e-12, 0.5)[trial % 3]
        ref_buf, buf = b.copy(), b.copy()
        want = metrics._score_in_place_numpy(ref_buf, cells, floor, top=(1, 2, 5, 200), with_entropy=True)
        got = metrics._score_in_place(buf, cells, floor, top=(1, 2, 5, 200), with_entropy=True,
                                      scratch=np.full(b.size, np.nan))
        assert list(got) == list(want)
        for key in want:
            np.testing.assert_array_equal(got[key].view(np.int64), want[key].view(np.int64),
                                          err_msg=f"{key} (trial {trial}, {n}x{h}x{w})")
        np.testing.assert_array_equal(buf.view(np.int64), ref_buf.view(np.int64))
        without = metrics._score_in_place(b.copy(), cells, floor, top=(3,))
        assert list(without) == ["cell_error", "top3", "log_likelihood"]
        np.testing.assert_array_equal(without["cell_error"], want["cell_error"])


def test_score_kernel_against_plain_loops(rng):
    """The kernel's scores read straight off their definitions, cell by cell (within a few
    ulps: the loops sum in another order)."""
    b = rng.random((5, 7, 9)) ** 4
    b[rng.random(b.shape) < 0.3] = 0.0
    b[:, 3, 4] += 0.01
    b[2] = 0.0
    b[2, 1, 1] = b[2, 5, 7] = 1.0                  # a tie of two
    cells = np.array([[3, 4], [0, 0], [1, 1], [6, 8], [2, 5]])
    got = metrics._score_in_place(b.copy(), cells, 1e-12, top=(1, 5), with_entropy=True)
    for i in range(len(b)):
        p = b[i] / sum(float(v) for v in b[i].flat)
        er = sum(p[r, c] * (r + 0.5) for r in range(7) for c in range(9))
        ec = sum(p[r, c] * (c + 0.5) for r in range(7) for c in range(9))
        assert got["cell_error"][i] == pytest.approx(math.hypot(math.floor(er) - cells[i, 0],
                                                                math.floor(ec) - cells[i, 1]))
        pt = p[tuple(cells[i])]
        greater = sum(v > pt * (1 + metrics.TIE_RTOL) for v in p.flat)
        tied = sum(v >= pt * (1 - metrics.TIE_RTOL) for v in p.flat) - greater
        for k in (1, 5):
            assert got[f"top{k}"][i] == min(max((k - greater) / tied, 0.0), 1.0)
        assert got["log_likelihood"][i] == pytest.approx(math.log(max(pt, 1e-12)), rel=1e-14)
        assert got["entropy"][i] == pytest.approx(-sum(v * math.log(v) for v in p.flat if v > 0),
                                                  rel=1e-12, abs=1e-15)
    assert got["top1"][2] == 0.5


def test_harness_scores_of_a_large_map_do_not_depend_on_the_chunk(rng):
    """More than 8192 cells (beyond the compiled kernel): numpy's einsum summed a batch of one
    belief in blocks of 8192, so the entropy of the step alone in its chunk (the last one,
    chunk=1) differed in the last bits from its value in a larger chunk; the entropy is now a
    sum along each belief, the same whatever the batch."""
    assert 100 * 97 > metrics.KERNEL_MAX_CELLS
    beliefs = rng.random((6, 100, 97)) ** 6
    cells = np.column_stack([rng.integers(0, 100, 6), rng.integers(0, 97, 6)])
    whole = metrics._score_in_place(beliefs.copy(), cells, 1e-12, top=(1, 5), with_entropy=True)
    for size in (1, 2, 4):
        for start in range(0, 6, size):
            part = metrics._score_in_place(beliefs[start:start + size].copy(), cells[start:start + size], 1e-12,
                                           top=(1, 5), with_entropy=True)
            alone = metrics.score(beliefs[start:start + size], cells[start:start + size], 1e-12, top=(1, 5),
                                  with_entropy=True)
            for key in whole:
                np.testing.assert_array_equal(part[key], whole[key][start:start + size], err_msg=f"{key} {size}")
                np.testing.assert_array_equal(alone[key], whole[key][start:start + size], err_msg=f"{key} {size}")


@pytest.mark.parametrize("cells_shape", [(8, 10), (91, 91)])      # the kernel's map, and one beyond it
def test_harness_scoring_reads_a_one_shot_top_once(rng, cells_shape):
    """``top`` read once: the kernel's checks consumed an iterator, so the reference (a
    map of more than 8192 cells, or a bad k) got it empty: no top-k scores, and k = 0 passed."""
    h, w = cells_shape
    b = rng.random((3, h, w))
    cells = np.column_stack([rng.integers(0, h, 3), rng.integers(0, w, 3)])
    want = metrics._score_in_place(b.copy(), cells, 1e-12, top=(1, 5))
    got = metrics._score_in_place(b.copy(), cells, 1e-12, top=iter((1, 5)))
    assert list(got) == list(want) == ["cell_error", "top1", "top5", "log_likelihood"]
    for key in want:
        np.testing.assert_array_equal(got[key], want[key])
    with pytest.raises(ValueError, match="k must be an integer >= 1"):
        metrics._score_in_place(b.copy(), cells, top=iter((1, 0)))


def test_harness_scoring_runs_the_kernel_up_to_its_limit_and_numpy_beyond(rng, monkeypatch):
    """The tests above compare ``_score_in_place`` with the numpy reference: they passed too
    with the kernel never run (every call sent to the reference). Valid input up to
    KERNEL_MAX_CELLS cells goes to the kernel alone, a larger map or a bad belief to numpy."""
    calls = []
    kernel, reference = metrics._score_kernel, metrics._score_in_place_numpy
    monkeypatch.setattr(metrics, "_score_kernel", lambda *a: calls.append("kernel") or kernel(*a))
    monkeypatch.setattr(metrics, "_score_in_place_numpy", lambda *a, **k: calls.append("numpy") or reference(*a, **k))
    for h, w, want in ((1, metrics.KERNEL_MAX_CELLS, ["kernel"]), (12, 12, ["kernel"]),
                       (1, metrics.KERNEL_MAX_CELLS + 1, ["numpy"])):
        calls.clear()
        b = rng.random((2, h, w))
        metrics._score_in_place(b, np.zeros((2, 2), dtype=np.int64), 1e-12, top=(1, 5), with_entropy=True,
                                scratch=np.empty(b.size))
        assert calls == want, (h, w)
    calls.clear()
    b[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        metrics._score_in_place(b[:, :, :100].copy(), np.zeros((2, 2), dtype=np.int64))
    assert calls == ["kernel", "numpy"]                 # found by the kernel, said by the reference


def test_the_compiled_log_probe_compares_the_kernel_with_numpy_to_the_bit(monkeypatch):
    """compiled_log_is_numpys() says False when numpy's log-likelihood or entropy differs
    from the kernel's in one last bit (as numpy's AVX-512 log does from libm's), and the
    harness then takes numpy's logs."""
    reference = metrics._score_in_place_numpy

    def off_by_one_ulp(key):
        def fake(*args, **kwargs):
            out = reference(*args, **kwargs)
            out[key] = np.nextafter(out[key], np.inf)
            return out
        return fake

    assert metrics.compiled_log_is_numpys.__wrapped__() is metrics.compiled_log_is_numpys()
    for key in ("log_likelihood", "entropy"):
        monkeypatch.setattr(metrics, "_score_in_place_numpy", off_by_one_ulp(key))
        assert metrics.compiled_log_is_numpys.__wrapped__() is False, key


@pytest.mark.parametrize("seed", range(3))
def test_scored_belief_is_as_belief_then_score_to_the_bit(seed, logs):
    """The env's step scores with :func:`metrics.scored_belief`, one compiled pass, where it
    called ``as_belief`` and then ``score(checked=True)``: the same normalized belief and
    scores, bit for bit, of the same types, for inputs of any dtype; a belief in another
    memory layout gives the scores of its C-order copy (``as_belief`` had summed it in
    memory order, so its last bits depended on the layout)."""
    rng = np.random.default_rng(seed)
    for trial in range(200):
        h, w = (int(v) for v in rng.integers(1, 30 if trial % 10 else 90, 2))
        b = rng.random((h, w)) ** rng.integers(1, 12)
        b[rng.random(b.shape) < rng.random()] = 0.0
        b[0, 0] += 1e-3
        if trial % 9 == 0:
            b[: max(1, h // 2)] = 0.3                            # ties
        if trial % 13 == 0:
            b = b / b.max() * 1.5e308                            # the sum overflows
        if trial % 17 == 0:
            b *= 1e-310                                          # subnormal sum
        # float32 or int64 would not hold the overflowing or subnormal values
        kind = 0 if trial % 13 == 0 or trial % 17 == 0 else trial % 4
        action = (lambda: b, lambda: b.astype(np.float32), lambda: (b * 1e6).astype(np.int64) + 1,
                  b.tolist)[kind]()
        cell = (int(rng.integers(h)), int(rng.integers(w)))
        got_b, got = metrics.scored_belief(action, (h, w), cell)
        want_b = as_belief(action, (h, w))
        want = metrics.score(want_b, cell, checked=True)
        assert list(got) == list(want) == ["cell_error", "top1", "log_likelihood"]
        for key in want:
            assert type(got[key]) is type(want[key]) is float
            assert got[key].hex() == want[key].hex(), (key, trial, h, w)
        np.testing.assert_array_equal(got_b.view(np.int64), want_b.view(np.int64))
        fortran = metrics.scored_belief(np.asfortranarray(b), (h, w), cell)
        c_order = metrics.scored_belief(b, (h, w), cell)
        assert fortran[1] == c_order[1]
        np.testing.assert_array_equal(fortran[0], c_order[0])


@pytest.mark.parametrize("bad, error, message", [
    (np.full((4, 5), np.nan), ValueError, "action contains NaN or inf"),
    (-np.ones((4, 5)), ValueError, "action has negative entries"),
    (np.zeros((4, 5)), ValueError, "action has no mass"),
    (np.ones((5, 4)), ValueError, r"action must have the map's shape \(4, 5\)"),
    (np.ones((4, 5), complex), TypeError, r"action must be a numeric array of shape \(4, 5\)"),
    ("uniform", TypeError, "action must be a numeric array"),
])
def test_scored_belief_refuses_what_as_belief_refuses_with_its_message(bad, error, message):
    with pytest.raises(error, match=message):
        metrics.scored_belief(bad, (4, 5), (1, 1), name="action")
    with pytest.raises(error, match=message):
        as_belief(bad, (4, 5), name="action")
