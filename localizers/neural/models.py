"""The two networks (torch).

``PaperNet`` — the report's network (DESIGN §6), for one map of fixed size:

    scan (bins) -> Dense 360 -> 180 -> 144 -> 72                     (tanh, or ReLU)
    map (H, W)  -> Conv1d over the rows (W filters, kernel 2, linear) x 2 -> MaxPool 2 -> flatten
    concat      -> Dense 132 (tanh) -> Dropout 0.1 -> Dense H*W -> softmax

The map branch sees the **true** map (the original code fed a scrambled copy; fixed here).
Since the map is constant for a trained network, its branch is computed once per map at
inference (:meth:`PaperNet.map_features`).

``PolarNet`` — the generalizing network (any map size at its cell size). It scores every
(cell, heading) by correlating a learned embedding of the scan with a learned embedding of
what the map looks like from that cell:

    scan  -> A sectors x (hit, proximity) of bins/A bins -> shared MLP per sector
             -> circular convolutions across sectors -> S (A, C)        (robot frame)
    map   -> per free cell, A world sectors of exact polar ray features from 5 points of
             the cell -> shared MLP per sector -> M (cell, A, C)          (world frame)
    score(cell, k) = sum_j <S[j], M[cell, (j + k) mod A]> for the A headings k * 2pi/A
    logit(cell) = logsumexp_k score(cell, k) ; occupied cells -> -inf ; softmax over cells

Rotating the robot by one sector is a cyclic shift of the scan sectors, so the score is
exactly equivariant to those rotations; everything is translation-invariant and shared
across cells, so one network serves maps of any size.

Cost. The map embedding is computed once per map (``reset``); per scan, the scores are one
``(A, A*C) x (A*C, cells)`` product, i.e. ``2 A^2 C`` flops per cell (``heading_scores``,
also used in training), or, in :meth:`PolarNet.cell_mass` for 8+ scans, about a quarter of
that through the DFT over sectors; plus one ``exp`` per (cell, heading), plus the scan
encoder (about ``2 A (F_scan + 7 width) width`` flops). The shipped ``general`` uses A = 8
sectors (45 deg headings; the rest of a heading is absorbed by the learned features), 8
channels and width 64; ``general-wide`` A = 12, 12 channels, width 96 (2.5x the flops a scan,
a little more accurate). The README has the measured figures (``benchmarks/bench_neural.py``).

One scan. A forward pass for a single scan is one to two dozen tensor operations on a few
hundred numbers each, and torch's cost per operation (oneDNN's set-up for ``gelu`` above all)
is most of its time. So ``NeuralLocalizer.update`` runs one scan through
:class:`PaperOneScan` / :class:`PolarOneScan` (:func:`one_scan_path`): the same weights and
operations in numpy, only the matrix products through torch (:func:`_mm`, on the one thread
``update`` uses). They copy the weights of a network in eval mode (rebuild them after
training); ``tests/test_neural.py`` checks both against the torch forward pass.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numba as nb
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["PaperNet", "PolarNet", "PaperOneScan", "PolarOneScan", "one_scan_path", "build_model", "ARCHS",
           "EXP_FLOOR", "exp_from_max_"]


# exp of -87..-104 is subnormal in float32, and subnormals are 10-100x slower on x86: a trained
# network puts most (cell, heading) pairs there. Clamping scores (less their maximum) at -80
# (exp = 1.8e-35 of the best) keeps every result normal and changes no probability by more.
EXP_FLOOR = -80.0


def exp_from_max_(z: np.ndarray, axis: int | None = None) -> np.ndarray:
    """numpy: ``exp(max(z - max(z), EXP_FLOOR))`` in place, the maximum taken along ``axis``
    (all of ``z`` for ``None``); the torch twin is ``PolarNet._exp_sum``."""
    z -= z.max(axis=axis, keepdims=True)
    np.maximum(z, np.float32(EXP_FLOOR), out=z)
    return np.exp(z, out=z)


def _act(name: str) -> nn.Module:
    if name == "tanh":
        return nn.Tanh()
    if name == "relu":
        return nn.ReLU()
    raise ValueError(f"activation must be 'tanh' or 'relu', got {name!r}")


class PaperNet(nn.Module):
    """See the module docstring. ``forward(scans, map_feat)`` returns logits ``(N, H*W)``."""

    def __init__(self, bins: int, height: int, width: int, activation: str = "tanh",
                 dropout: float = 0.1, mask_occupied: bool = False) -> None:
        super().__init__()
        if height < 4 or width < 1:
            raise ValueError(f"PaperNet needs a map of at least 4 rows, got {height}x{width}")
        self.bins, self.height, self.width = int(bins), int(height), int(width)
        self.mask_occupied = bool(mask_occupied)
        self.scan_mlp = nn.Sequential(
            nn.Linear(bins, 360), _act(activation), nn.Linear(360, 180), _act(activation),
            nn.Linear(180, 144), _act(activation), nn.Linear(144, 72), _act(activation))
        # Keras Conv1D over (rows, cols): sequence = rows, channels = columns.
        self.map_conv1 = nn.Conv1d(width, width, kernel_size=2)
        self.map_conv2 = nn.Conv1d(width, width, kernel_size=2)
        self.map_pool = nn.MaxPool1d(2)
        n_map = width * ((height - 2) // 2)
        self.head = nn.Sequential(nn.Linear(72 + n_map, 132), _act(activation), nn.Dropout(dropout),
                                  nn.Linear(132, height * width))

    def map_features(self, grid: torch.Tensor) -> torch.Tensor:
        """``(H, W)`` or ``(N, H, W)`` occupancy (1 = occupied) -> ``(N, W * ((H-2)//2))``."""
        x = grid if grid.dim() == 3 else grid.unsqueeze(0)
        if tuple(x.shape[1:]) != (self.height, self.width):
            raise ValueError(f"this network is for {self.height}x{self.width} maps, got {tuple(x.shape[1:])}")
        x = x.transpose(1, 2)                     # (N, channels = W, length = H)
        x = self.map_pool(self.map_conv2(self.map_conv1(x)))
        return x.transpose(1, 2).flatten(1)      # Keras flattens (length, channels)

    def forward(self, scans: torch.Tensor, map_feat: torch.Tensor,
                occupied: torch.Tensor | None = None) -> torch.Tensor:
        z = self.scan_mlp(scans)
        m = map_feat.expand(z.shape[0], -1) if map_feat.shape[0] == 1 else map_feat
        logits = self.head(torch.cat([z, m], dim=1))
        if self.mask_occupied and occupied is not None:
            logits = logits.masked_fill(occupied.reshape(1, -1).bool(), -1e9)
        return logits


class _CircConv(nn.Module):
    """Residual circular 1-D convolution across sectors: (..., A, C) -> (..., A, C)."""

    def __init__(self, channels: int, kernel: int = 3) -> None:
        super().__init__()
        self.pad = kernel // 2
        self.conv = nn.Conv1d(channels, channels, kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shp = x.shape
        y = x.reshape(-1, shp[-2], shp[-1]).transpose(1, 2)
        y = F.pad(y, (self.pad, self.pad), mode="circular")
        y = self.conv(y).transpose(1, 2).reshape(shp)
        return x + F.gelu(y)


class PolarNet(nn.Module):
    """See the module docstring.

    ``encode_map(polar)``: ``(cells, A, F_map)`` -> ``(cells, A*C)``;
    ``encode_scan(sectors)``: ``(N, A, F_scan)`` -> ``(N, A, C)``;
    ``forward(sectors, map_emb)`` -> log-likelihood scores ``(N, cells)`` (un-normalized);
    ``probabilities(sectors, map_spectrum(map_emb))`` -> their softmax over cells (fast inference).
    """

    def __init__(self, sectors: int, scan_features: int, map_features: int, channels: int = 8,
                 hidden: int = 64, scan_convs: int = 2) -> None:
        super().__init__()
        self.sectors, self.channels = int(sectors), int(channels)
        self.scan_in = nn.Sequential(nn.Linear(scan_features, hidden), nn.GELU(),
                                     nn.Linear(hidden, hidden), nn.GELU())
        self.scan_ctx = nn.Sequential(*[_CircConv(hidden) for _ in range(scan_convs)])
        self.scan_out = nn.Linear(hidden, channels)
        self.map_mlp = nn.Sequential(nn.Linear(map_features, hidden), nn.GELU(),
                                     nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, channels))
        self.log_scale = nn.Parameter(torch.zeros(()))
        # index table for the A cyclic shifts of the scan embedding
        a = torch.arange(self.sectors)
        self.register_buffer("shift_index", (a[None, :] - a[:, None]) % self.sectors, persistent=False)

    def encode_map(self, polar: torch.Tensor) -> torch.Tensor:
        return self.map_mlp(polar).flatten(-2)

    def encode_scan(self, sectors: torch.Tensor) -> torch.Tensor:
        return self.scan_out(self.scan_ctx(self.scan_in(sectors)))

    def heading_scores(self, sectors: torch.Tensor, map_emb: torch.Tensor) -> torch.Tensor:
        """``(N, A, F_scan)`` scan sectors, ``(cells, A*C)`` map embedding -> ``(N, A, cells)``:
        the score of every cell for each of the A headings ``k * 2 pi / A``."""
        return self._rolled_scores(self.encode_scan(sectors), map_emb.T) * self.log_scale.exp()

    def _rolled_scores(self, s: torch.Tensor, map_emb_t: torch.Tensor) -> torch.Tensor:
        """``(N, A, C)`` scan embedding, ``(A*C, cells)`` transposed map embedding ->
        ``(N, A, cells)`` correlations at every heading (the direct product)."""
        n = s.shape[0]
        # rolled[n, k, a] = s[n, (a - k) mod A]: the scan as seen with heading k
        rolled = s[:, self.shift_index]                                 # (N, K, A, C)
        scores = rolled.reshape(n * self.sectors, -1) @ map_emb_t      # (N*K, cells)
        return scores.reshape(n, self.sectors, -1)

    def forward(self, sectors: torch.Tensor, map_emb: torch.Tensor) -> torch.Tensor:
        """Cell log-likelihood scores ``(N, cells)``: the headings marginalized (uniform prior)."""
        return torch.logsumexp(self.heading_scores(sectors, map_emb), dim=1) - math.log(self.sectors)

    # ------------------------------------------------------------ fast inference
    # score[k] = sum_j <s[j], m[(j + k) mod A]> is a circular cross-correlation over sectors,
    # so with real DFTs over the sector axis, S[f] and M[f] (f = 0 .. A//2):
    #     P[f] = sum_c conj(S[f, c]) M[f, c],        score = irfft(P, n=A)
    # P costs ~4C real flops per (cell, real DOF of P) and the irfft is a fixed (A x A) real
    # matrix W, so a cell costs ~2A(2C) + 2A^2 flops instead of 2A^2 C (4x fewer at C = 12).
    # Scans per call from which the spectral path is used: at 1 scan the direct product is
    # faster, at 8+ the spectral one (benchmarks/bench_neural.py prints both).
    SPECTRAL_FROM = 8
    # Bytes of the spectral map-side product's (R x scans x cells) products and (A x scans x
    # cells) scores per pass (float32): a pass of ~2 MB stays in a core's L2 cache for the
    # operations that follow (15 scans of `general` on a 2,000-cell map, 10 of `general-wide`);
    # one pass for a whole chunk of 256 scans goes out to the shared cache and memory.
    # benchmarks/bench_neural.py times both in the same run: 2 MB passes were faster in 16 of
    # 19 runs of `general-wide` (median 1.09x) and in 12 of 12 of `general` at c6818f3
    # (1.11-2.08x, median 1.70x). The scan encoder
    # runs on the whole call at once: its small matrix products get faster with more scans.
    MAP_PASS_BYTES = 2 << 20

    def _irfft_basis(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``W (A, R)`` and the ``R`` (frequency, re/im) pairs with a non-zero column:
        ``score = W @ [Re P[f0], Im P[f0], ...]``. R = A (the imaginary parts of the
        constant and, for even A, the Nyquist term never reach a real signal)."""
        a = self.sectors
        nf = a // 2 + 1
        cols, keep = [], []
        for f in range(nf):
            for r, unit in enumerate((1.0, 1.0j)):
                v = torch.zeros(nf, dtype=torch.complex128)
                v[f] = unit
                col = torch.fft.irfft(v, n=a)
                if col.abs().max() > 1e-12:
                    cols.append(col)
                    keep.append(2 * f + r)
        return torch.stack(cols, dim=1).float(), torch.tensor(keep)

    def map_spectrum(self, map_emb: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-map precomputation for :meth:`probabilities`: ``(cells, A*C)`` map embedding
        -> its sector spectrum as ``R`` real ``(2C, cells)`` matrices, and ``W``."""
        a, c = self.sectors, self.channels
        mh = torch.fft.rfft(map_emb.reshape(-1, a, c).double(), dim=1)   # (cells, F, C)
        mr, mi = mh.real, mh.imag
        # [Sr, Si] @ [[Mr, Mi], [Mi, -Mr]] = [Re, Im] of sum_c conj(S) M
        right = torch.stack([torch.cat([mr, mi], dim=2), torch.cat([mi, -mr], dim=2)], dim=2)
        w, keep = (t.to(map_emb.device) for t in self._irfft_basis())
        right = right.flatten(1, 2)[:, keep]                                # (cells, R, 2C)
        # the direct path's operand stored transposed: a contiguous (A*C, cells) matrix made
        # the one-scan product 1.3-1.8x faster than the transposed view (both shipped networks,
        # benchmarks/bench_neural_parts.py)
        return {"emb": map_emb, "emb_t": map_emb.T.contiguous(),
                "right": right.permute(1, 2, 0).float().contiguous(), "W": w, "keep": keep}

    @torch.inference_mode()
    def probabilities(self, sectors: torch.Tensor, map_spec: dict[str, torch.Tensor]) -> torch.Tensor:
        """``softmax(forward(sectors, map_emb), dim=1)`` for inference (``map_spec =
        map_spectrum(map_emb)``): :meth:`cell_mass` normalized per scan."""
        mass = self.cell_mass(sectors, map_spec)
        return mass / mass.sum(dim=1, keepdim=True)

    @torch.inference_mode()
    def cell_mass(self, sectors: torch.Tensor, map_spec: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(N, cells)``, proportional per scan to :meth:`probabilities`: the heading scores
        through the spectrum (see above), then one pass of ``exp``. The belief over cells is
        ``sum_k exp(score[cell, k])`` normalized, so neither the logsumexp over headings nor a
        log/exp round trip is needed; subtracting each scan's largest score first keeps it in
        range (the largest mass of a scan is at least 1). Runs in inference mode (no
        autograd), whatever the caller's mode."""
        n = sectors.shape[0]
        # scaled before the products: A*C numbers a scan instead of A*cells scores
        s = self.encode_scan(sectors) * self.log_scale.exp()               # (N, A, C)
        if n < self.SPECTRAL_FROM:        # a few scans: the direct product has fewer, larger ops
            prob = self._exp_sum(self._rolled_scores(s, map_spec["emb_t"]).transpose(0, 1))   # (A, N, cells)
        else:
            sh = torch.fft.rfft(s, dim=1)                                   # (N, F, C)
            left = torch.cat([sh.real, sh.imag], dim=2).repeat_interleave(2, dim=1)[:, map_spec["keep"]]
            left = left.transpose(0, 1).contiguous()                        # (R, N, 2C)
            right, w = map_spec["right"], map_spec["W"]
            cells = right.shape[2]
            step = max(1, self.MAP_PASS_BYTES // ((left.shape[0] + self.sectors) * cells * 4))
            prob = torch.empty(n, cells, dtype=right.dtype, device=right.device)
            for i in range(0, n, step):
                p = torch.bmm(left[:, i:i + step], right)                    # (R, n_i, cells)
                z = (w @ p.reshape(p.shape[0], -1)).view(self.sectors, p.shape[1], -1)
                self._exp_sum(z, out=prob[i:i + step])
        return prob

    @staticmethod
    def _exp_sum(z: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """``(A, N, cells)`` heading scores -> ``sum_k exp(z - max)`` ``(N, cells)`` (into
        ``out`` if given), the maximum taken per scan; ``z`` is overwritten."""
        z.sub_(z.amax(dim=(0, 2), keepdim=True))
        return torch.sum(z.clamp_(min=EXP_FLOOR).exp_(), dim=0, out=out)

@nb.vectorize(["float32(float32)"], cache=True)
def _gelu(x):  # pragma: no cover - compiled
    return np.float32(0.5) * x * (np.float32(1.0) + math.erf(x * np.float32(0.7071067811865476)))


_NUMPY_ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda v: np.maximum(v, np.float32(0.0)), nn.GELU: _gelu}


def _mm(x: np.ndarray, w: torch.Tensor) -> np.ndarray:
    """``x @ w`` for a numpy ``x`` through torch (MKL on torch's threads, which ``update``
    sets to one): numpy's OpenBLAS would start its own threads for these sizes."""
    return torch.mm(torch.from_numpy(x).reshape(-1, w.shape[0]), w).numpy().reshape(*x.shape[:-1], w.shape[1])


class _NumpyStack:
    """An eval-mode ``Linear`` / ``Tanh`` / ``ReLU`` / ``GELU`` / ``Dropout`` stack as numpy
    steps on float32 copies of its weights (dropout is the identity in eval mode)."""

    def __init__(self, stack: nn.Module) -> None:
        self.steps: list[Any] = []
        for m in stack if isinstance(stack, nn.Sequential) else [stack]:
            if isinstance(m, nn.Linear):
                self.steps.append((m.weight.detach().float().cpu().T.contiguous(),
                                   m.bias.detach().float().cpu().numpy().copy()))
            elif type(m) in _NUMPY_ACTIVATIONS and not (isinstance(m, nn.GELU) and m.approximate != "none"):
                self.steps.append(_NUMPY_ACTIVATIONS[type(m)])
            elif not isinstance(m, nn.Dropout):
                raise TypeError(f"no numpy form for {type(m).__name__}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for step in self.steps:
            x = _mm(x, step[0]) + step[1] if isinstance(step, tuple) else step(x)
        return x


class PaperOneScan:
    """:class:`PaperNet`'s forward pass for one scan in numpy (see the module docstring):
    :meth:`logits` ``(bins,)`` normalized scan and ``(1, n_map)`` map features -> ``(H*W,)``,
    as ``forward`` without the occupied mask. Copies the weights of a network in eval mode."""

    def __init__(self, net: PaperNet) -> None:
        with torch.no_grad():
            self.scan_mlp, self.head = _NumpyStack(net.scan_mlp), _NumpyStack(net.head)

    def logits(self, scan: np.ndarray, map_feat: np.ndarray) -> np.ndarray:
        return self.head(np.concatenate([self.scan_mlp(scan), map_feat[0]]))


class PolarOneScan:
    """:class:`PolarNet`'s inference for one scan in numpy (see the module docstring):
    :meth:`cell_mass` ``(A, F_scan)`` sectors -> ``(cells,)``, proportional to the belief, as
    :meth:`PolarNet.cell_mass` with the direct product. Copies the weights of a network in
    eval mode."""

    def __init__(self, net: PolarNet) -> None:
        with torch.no_grad():
            self.scan_in, self.scan_out = _NumpyStack(net.scan_in), _NumpyStack(net.scan_out)
            # the circular convolutions as a gather of the k neighbouring sectors and one
            # product: y[t] = sum_j W[:, :, j] x[(t + j - k//2) mod A], so row j * C + c of the
            # flat weight is W[:, c, j]
            self.scan_ctx = []
            for cc in net.scan_ctx:
                w = cc.conv.weight.detach().float().cpu()                    # (C_out, C_in, k)
                k = w.shape[2]
                t, j = np.arange(net.sectors)[:, None], np.arange(k)[None, :]
                self.scan_ctx.append((w.permute(2, 1, 0).reshape(-1, w.shape[0]).contiguous(),
                                      cc.conv.bias.detach().float().cpu().numpy().copy(),
                                      (t + j - k // 2) % net.sectors))
            self.scale = np.float32(net.log_scale.exp().item())
        self.shift_index = net.shift_index.cpu().numpy()

    def encode(self, sectors: np.ndarray) -> np.ndarray:
        """``(A, F_scan)`` float32 scan sectors -> ``(A, C)``, the scores' scale applied."""
        h = self.scan_in(sectors)
        for w, b, neighbours in self.scan_ctx:
            h = h + _gelu(_mm(h[neighbours].reshape(h.shape[0], -1), w) + b)
        return self.scan_out(h) * self.scale

    def cell_mass(self, sectors: np.ndarray, map_spec: dict[str, torch.Tensor]) -> np.ndarray:
        s = self.encode(sectors)
        rolled = s[self.shift_index].reshape(s.shape[0], -1)              # (K, A*C)
        return exp_from_max_(_mm(rolled, map_spec["emb_t"])).sum(axis=0)  # (K, cells) -> (cells,)


def one_scan_path(net: nn.Module) -> PaperOneScan | PolarOneScan:
    """The numpy one-scan form of a network (what ``NeuralLocalizer.update`` runs on CPU)."""
    if isinstance(net, PaperNet):
        return PaperOneScan(net)
    if isinstance(net, PolarNet):
        return PolarOneScan(net)
    raise TypeError(f"no one-scan path for {type(net).__name__}")


ARCHS = ("paper", "polar")


def build_model(arch: Mapping[str, Any]) -> nn.Module:
    """A fresh network from the ``architecture`` part of a checkpoint config: a dict with a
    ``kind`` in :data:`ARCHS` and the keyword arguments of that network. Anything else is a
    ValueError saying what was wrong."""
    if not isinstance(arch, Mapping):
        raise ValueError(f"architecture must be a dict with a 'kind' in {ARCHS} and the network's "
                         f"arguments, got {type(arch).__name__} {arch!r}")
    kind = arch.get("kind")
    kw = {k: v for k, v in arch.items() if k != "kind"}
    try:
        if kind == "paper":
            return PaperNet(**kw)
        if kind == "polar":
            kw.pop("sub", None)
            return PolarNet(**kw)
    except (TypeError, RuntimeError) as exc:
        # torch's layers reject negative sizes with a RuntimeError, wrong types with a TypeError
        raise ValueError(f"invalid {kind} architecture {dict(arch)}: {exc}") from None
    raise ValueError(f"unknown architecture kind {kind!r}; known: {ARCHS}")
