"""The generalizing network's inference, part by part, on one thread (paper-50x50).

    python benchmarks/bench_neural_parts.py [--repeats R]

Each line is a part of ``NeuralLocalizer``'s inference against the form it replaced, on the
same inputs in the same run (these machines are noisy: compare the ratios):

* oneDNN's ``gelu`` (torch's default for float32) on one scan's activations, against
  torch's own kernel (oneDNN switched off for the measurement only);
* the one-scan direct product with the map embedding stored transposed and contiguous
  (``map_spec["emb_t"]``) against the transposed view of ``map_spec["emb"]``;
* the float64 belief written by the numba pass (``_scatter_beliefs``) against the torch form
  (convert, normalize, zero, ``index_copy_``), chunks of 256;
* ``general`` against ``general-wide``: ``update_batch`` (one worker) and ``update``;
* and the torch profiler's split of ``general``'s ``update_batch`` (one worker).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch.nn import functional as F

from _timing import best_time, median_time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    torch.set_num_threads(1)

    import localizers
    from beliefloc_gym import LidarSpec, builtin_map
    from beliefloc_gym.data import collect_samples
    from localizers.neural.features import scan_sector_features
    from localizers.neural.localizer import _scatter_beliefs

    m = builtin_map("paper-50x50")
    scans = collect_samples(m, 2048, seed=0).scans
    locs = {}
    for ck in ("general", "general-wide"):
        locs[ck] = localizers.make("neural", checkpoint=ck, device="cpu", batch_threads=1)
        locs[ck].reset(m, LidarSpec())
    rows = []

    def row(name: str, new: float, old: float, unit: str) -> None:
        rows.append((name, new, old, unit))

    with torch.inference_mode():
        net = locs["general"].model
        h = net.scan_in(torch.as_tensor(scan_sector_features(scans[:1], 10.0, net.sectors)))
        onednn = median_time(lambda: F.gelu(h), 2000)
        with torch.backends.mkldnn.flags(enabled=False):
            native = median_time(lambda: F.gelu(h), 2000)
        row(f"`general` gelu on one scan ({h.numel()} numbers): oneDNN (default) vs torch's kernel",
            1e6 * onednn, 1e6 * native, "µs/call")

        for ck, loc in locs.items():
            spec, net = loc._map_spec, loc.model
            s = net.encode_scan(torch.as_tensor(scan_sector_features(scans[:1], 10.0, net.sectors)))
            rolled = s[:, net.shift_index].reshape(net.sectors, -1)
            emb_t, emb = spec["emb_t"], spec["emb"]
            new = median_time(lambda: rolled @ emb_t, 2000)
            old = median_time(lambda: rolled @ emb.T, 2000)
            row(f"`{ck}` one-scan product: contiguous (A*C, cells) vs transposed view", 1e6 * new, 1e6 * old, "µs")

        loc = locs["general"]
        mass = loc.model.cell_mass(torch.as_tensor(scan_sector_features(scans[:256], 10.0, 8)), loc._map_spec).numpy()
        out = np.empty((256, m.grid.size))
        free, occ = loc._free_idx, loc._occupied_idx
        free_t = torch.from_numpy(free)

        def torch_form() -> None:
            p = torch.from_numpy(mass).double()
            p = p / p.sum(dim=1, keepdim=True)
            flat = torch.from_numpy(out)
            flat.zero_()
            flat.index_copy_(1, free_t, p)

        torch_form()
        ref = out.copy()
        _scatter_beliefs(mass, free, occ, out)
        assert np.allclose(out, ref, rtol=1e-6, atol=0)
        new = best_time(lambda: _scatter_beliefs(mass, free, occ, out), 5 * a.repeats) / 256
        old = best_time(torch_form, 5 * a.repeats) / 256
        row("`general` float64 beliefs, chunk of 256: numba pass vs torch form", 1e6 * new, 1e6 * old, "µs/scan")

    g, w = locs["general"], locs["general-wide"]
    for loc in (g, w):
        loc.update_batch(scans[:256])
    # The two networks alternate, round by round, on the same scans: timed one after the other
    # (and `update` on different scans) the ratio ran from 0.35x to 1.64x (benchmark review).
    tb: dict[str, list[float]] = {"general": [], "general-wide": []}
    t1: dict[str, list[float]] = {"general": [], "general-wide": []}
    for _ in range(max(3, a.repeats)):
        for k in ("general", "general-wide"):
            tb[k].append(best_time(lambda: locs[k].update_batch(scans), 1))
        for k in ("general", "general-wide"):
            t1[k].append(float(np.median([median_time(lambda: locs[k].update(s), 1) for s in scans[:100]])))
    tb_g, tb_w, t1_g, t1_w = (float(np.median(v)) for v in (tb["general"], tb["general-wide"],
                                                             t1["general"], t1["general-wide"]))
    row("`update_batch`, 2,048 scans, one worker: `general` vs `general-wide` (alternated, median)",
        len(scans) / tb_g, len(scans) / tb_w, "scans/s")
    row("`update` (one scan, the same 100 scans each): `general` vs `general-wide` (alternated, median)",
        1e3 * t1_g, 1e3 * t1_w, "ms")

    print(f"torch {torch.__version__}, one thread, paper-50x50\n")
    print("| part | this | the other | unit | ratio (other / this; for scans/s this / other) |")
    print("|---|---|---|---|---|")
    for name, new, old, unit in rows:
        ratio = new / old if unit == "scans/s" else old / new
        print(f"| {name} | {new:,.2f} | {old:,.2f} | {unit} | {ratio:.2f}x |")

    from torch.profiler import profile

    with profile() as prof:
        g.update_batch(scans)
    print(f"\ntorch profiler, `general` `update_batch` of {len(scans)} scans (chunks of 256, one worker), "
          "self CPU time per scan:\n")
    print("| operation | µs/scan |")
    print("|---|---|")
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events)
    for e in events[:12]:
        print(f"| {e.key} | {e.self_cpu_time_total / len(scans):.1f} |")
    print(f"| all torch operations | {total / len(scans):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
