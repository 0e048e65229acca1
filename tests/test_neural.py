"""Neural localizers: paper network, generalizing network, training, checkpoints, bad input."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import localizers  # noqa: E402
from beliefloc_gym import LidarSpec, OccupancyMap, builtin_map  # noqa: E402
from beliefloc_gym.data import MapFamily, collect_samples  # noqa: E402
from beliefloc_gym.data.format import Dataset  # noqa: E402
from localizers.neural import NeuralLocalizer, load_checkpoint, load_model, save_checkpoint  # noqa: E402
from localizers.neural.checkpoint import shipped_names  # noqa: E402
from localizers.neural.features import polar_map_features, scan_sector_features  # noqa: E402
from localizers.neural.models import PaperNet, PolarNet  # noqa: E402
from localizers.neural.training import (TrainOptions, last_path, paper_map_tensor, train_paper,  # noqa: E402
                                        train_polar)

SPEC = LidarSpec()


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def p10():
    return builtin_map("paper-10x10")


@pytest.fixture(scope="module")
def p10_data(p10):
    return collect_samples(p10, 400, seed=11)


@pytest.fixture(scope="module")
def paper_ckpt(tmp_path_factory, p10_data):
    out = tmp_path_factory.mktemp("ck") / "paper.pt"
    train_paper(p10_data, out, loss="kl", opts=TrainOptions(epochs=2, batch_size=64, progress=False))
    return out


def _family_data(n_maps=6, per=24, size=(14, 18), seed=0):
    fam = MapFamily(size=size, cell_size=2.0)
    rng = np.random.default_rng(seed)
    parts = [collect_samples(fam.sample(rng), per, seed=rng) for _ in range(n_maps)]
    return Dataset(scans=np.concatenate([p.scans for p in parts]), poses=np.concatenate([p.poses for p in parts]),
                   cells=np.concatenate([p.cells for p in parts]),
                   map_index=np.repeat(np.arange(n_maps), per), grids=[p.grids[0] for p in parts],
                   origins=np.zeros((n_maps, 2)), cell_size=2.0, spec=SPEC, meta={"family": fam.to_dict()},
                   map_names=[p.map_names[0] for p in parts])


@pytest.fixture(scope="module")
def polar_ckpt(tmp_path_factory):
    out = tmp_path_factory.mktemp("ck") / "polar.pt"
    train_polar(_family_data(), out, arch={"channels": 4, "hidden": 16},
                opts=TrainOptions(epochs=1, batch_size=24, lr=2e-3, val_fraction=0.2, progress=False))
    return out


def _float64_beliefs(loc, scans):
    """``loc``'s beliefs of ``(n, bins)`` scans with its network run in float64 on the same
    inputs (its float32 map features, the same exp floor): the exact value that every float32
    path of :class:`NeuralLocalizer` rounds."""
    from localizers.neural.features import normalize_scans
    from localizers.neural.models import EXP_FLOOR

    net = copy.deepcopy(loc.model).double()
    with torch.no_grad():
        if loc.arch == "paper":
            x = torch.as_tensor(normalize_scans(scans, loc.config["scan_norm"])).double()
            z = net(x, loc._map_feat.double()).numpy()[:, loc._free_idx]
            mass = np.exp(np.maximum(z - z.max(axis=1, keepdims=True), EXP_FLOOR))
        else:
            x = torch.as_tensor(scan_sector_features(scans, loc.spec.max_range,
                                                     loc.config["features"]["sectors"])).double()
            z = net.heading_scores(x, loc._map_spec["emb"].double()).numpy()       # (n, A, cells)
            mass = np.exp(np.maximum(z - z.max(axis=(1, 2), keepdims=True), EXP_FLOOR)).sum(axis=1)
    n, (h, w), k = len(scans), loc.map.shape, loc._refine
    fine = np.zeros((n, loc.map_input.numel()))
    fine[:, loc._free_idx] = mass / mass.sum(axis=1, keepdims=True)
    return fine.reshape(n, h, k, w, k).sum(axis=(2, 4)) if k > 1 else fine.reshape(n, h, w)


def assert_same_to_rounding(got, want, loc, scans, factor=4.0):
    """``got`` and ``want``, two float32 computations of ``loc``'s beliefs of ``scans``, agree
    in log belief to ``factor`` times ``want``'s own rounding error, its distance to
    :func:`_float64_beliefs`; that error itself must be far below anything a wrong model gives.

    The tolerance scales with the network. A fixed rtol of 1e-5 held for the small fixtures
    (scores of about 1), but update and update_batch of the shipped networks differ by 5e-5 to
    1.4e-4 relative: 0.8 to 2.6 times the batch path's rounding error, measured on 3 and 30
    scans of each. The fixtures' pairs differ by 0 to 1.7 times it."""
    scans = np.atleast_2d(scans)
    shape = (len(scans),) + loc.map.shape
    got, want = got.reshape(shape), want.reshape(shape)
    np.testing.assert_array_equal(got == 0, want == 0)          # the same occupied cells
    pos = want > 0
    err = np.abs(np.log(want[pos]) - np.log(_float64_beliefs(loc, scans)[pos])).max()
    assert err < 1e-3, f"the reference path is {err:.3g} from the float64 network in log belief"
    diff = np.abs(np.log(got[pos]) - np.log(want[pos])).max()
    assert diff <= factor * err + 1e-12, (
        f"log beliefs differ by {diff:.3g}, over {factor} x the float32 rounding {err:.3g}")


# ---------------------------------------------------------------------------- import hygiene
def test_import_localizers_and_demo_do_not_import_torch(tmp_path):
    code = ("import sys, localizers, beliefloc_gym, beliefloc_gym.data, beliefloc_gym.commands.collect;"
            "from beliefloc_gym.cli import main;"
            f"main(['demo', '--steps', '1', '--out', {str(tmp_path)!r}]);"
            "assert 'neural' in localizers.available();"
            "assert 'torch' not in sys.modules, 'torch was imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


# ---------------------------------------------------------------------------- paper network
def test_paper_network_shapes_follow_the_paper():
    net = PaperNet(720, 12, 12)
    assert [m.out_features for m in net.scan_mlp if isinstance(m, torch.nn.Linear)] == [360, 180, 144, 72]
    assert net.map_conv1.in_channels == net.map_conv1.out_channels == 12 and net.map_conv1.kernel_size == (2,)
    assert net.head[0].in_features == 72 + 12 * 5 == 132 and net.head[0].out_features == 132
    assert isinstance(net.head[2], torch.nn.Dropout) and net.head[2].p == 0.1
    assert net.head[3].out_features == 144
    assert isinstance(PaperNet(720, 12, 12, activation="relu").scan_mlp[1], torch.nn.ReLU)


def test_tiny_training_run_overfits_64_samples(tmp_path, p10):
    big = collect_samples(p10, 200, seed=3)
    ds = big.subset(np.flatnonzero((big.scans >= 0).any(axis=1))[:64])   # empty scans are all alike
    assert len(ds) == 64
    opts = TrainOptions(epochs=120, batch_size=64, lr=3e-3, val_fraction=0.0, patience=1000, progress=False)
    with pytest.warns(UserWarning, match="without a held-out set"):
        res = train_paper(ds, tmp_path / "o.pt", loss="ce", dropout=0.0, label_smoothing=0.0, opts=opts)
    first, last = res.history[0]["train_loss"], res.history[-1]["train_loss"]
    assert last < first / 10, (first, last)


def test_polar_network_learns(tmp_path):
    """The generalizing network is structured (cells that look alike stay alike), so it
    cannot memorize; it must still learn quickly on a few maps. Fine headings (36 sectors) so
    that the loss can fall far: with the shipped 30 deg headings the scans of these tiny maps
    stay ambiguous (the shipped network's accuracy is tested on real maps below)."""
    ds = _family_data(n_maps=2, per=32, size=(12, 14), seed=5)
    opts = TrainOptions(epochs=60, batch_size=32, lr=5e-3, val_fraction=0.0, patience=1000, progress=False)
    with pytest.warns(UserWarning, match="without a held-out set"):
        res = train_polar(ds, tmp_path / "g.pt", arch={"sectors": 36, "sub": 2, "channels": 8, "hidden": 32},
                          opts=opts, maps_per_batch=2)
    first, last = res.history[0]["train_loss"], res.history[-1]["train_loss"]
    assert last < first / 4, (first, last)


def test_map_input_is_the_true_map(paper_ckpt, p10, p10_data):
    """Regression test for the original code's bug (it fed a scrambled copy of the map)."""
    loc = NeuralLocalizer(paper_ckpt)
    seen = []
    hook = loc.model.map_conv1.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].detach().clone()))
    loc.reset(p10, SPEC)
    hook.remove()
    grid = torch.tensor(p10.grid, dtype=torch.float32)
    assert torch.equal(loc.map_input, grid)                        # the tensor fed is the grid ...
    assert torch.equal(seen[0][0], grid.T)                        # ... as (channels=cols, length=rows)
    assert torch.equal(paper_map_tensor(p10.grid), grid)          # and training feeds the same
    scans = p10_data.scans[:16]
    b1 = loc.update_batch(scans)
    # another map of the same size gives another answer (the map really is an input)
    g = p10.grid.copy()
    g[1:5, 3:7] = 1
    other = OccupancyMap(g, cell_size=10.0)
    with pytest.warns(UserWarning, match="differs from the map"):
        loc.reset(other, SPEC)
    b2 = loc.update_batch(scans)
    both = p10.free_mask & other.free_mask
    r1 = b1[:, both] / b1[:, both].sum(1, keepdims=True)    # compare on the cells free in both maps
    r2 = b2[:, both] / b2[:, both].sum(1, keepdims=True)
    assert np.abs(r1 - r2).max() > 1e-5                      # exactly 0 if the map were ignored
    # transposing or flipping the map (a scrambled input) also changes the output
    sym = OccupancyMap(p10.grid[::-1].copy(), cell_size=10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loc.reset(sym, SPEC)
    assert torch.equal(loc.map_input, torch.as_tensor(p10.grid[::-1].copy(), dtype=torch.float32))


def test_checkpoint_round_trip(paper_ckpt, tmp_path, p10, p10_data):
    obj = load_checkpoint(paper_ckpt)
    cfg = obj["config"]
    json.dumps(cfg)  # JSON-serializable
    assert cfg["architecture"]["kind"] == "paper" and cfg["lidar"] == SPEC.to_dict()
    assert np.array_equal(np.asarray(cfg["map"]["grid"]), p10.grid) and cfg["cell_size"] == 10.0
    assert cfg["scan_norm"]["kind"] == "range_scale" and "git" in cfg
    model, _ = load_model(paper_ckpt)
    path2 = save_checkpoint(tmp_path / "copy.pt", model, {k: v for k, v in cfg.items() if k != "weights_dtype"})
    a = NeuralLocalizer(paper_ckpt)
    b = NeuralLocalizer(path2)
    a.reset(p10, SPEC)
    b.reset(p10, SPEC)
    scans = p10_data.scans[:32]
    np.testing.assert_array_equal(a.update_batch(scans), b.update_batch(scans))
    # float16 storage (shipping) stays within 1e-2 relative on the belief
    half = save_checkpoint(tmp_path / "half.pt", model, {k: v for k, v in cfg.items() if k != "weights_dtype"},
                           half=True)
    c = NeuralLocalizer(half)
    c.reset(p10, SPEC)
    np.testing.assert_allclose(c.update_batch(scans), a.update_batch(scans), rtol=2e-2, atol=1e-4)
    # weights_only loading: the file holds nothing but tensors and plain data
    torch.load(paper_ckpt, weights_only=True)


def test_belief_scatter_kernel_matches_numpy():
    from localizers.neural.localizer import _scatter_beliefs

    rng = np.random.default_rng(0)
    free = rng.random(50) > 0.3
    mass = rng.random((4, free.sum())).astype(np.float32)
    out = np.full((4, 50), np.nan)
    _scatter_beliefs(mass, np.flatnonzero(free), np.flatnonzero(~free), out)
    ref = np.zeros((4, 50))
    ref[:, free] = mass / mass.astype(np.float64).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=0)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_one_scan_numpy_path_matches_the_paper_network(activation):
    """``PaperOneScan`` (numpy, what ``update`` runs for one scan) against ``PaperNet.forward``."""
    from localizers.neural.models import one_scan_path

    torch.manual_seed(3)
    net = PaperNet(720, 12, 12, activation=activation).eval()
    x, grid = torch.rand(5, 720), (torch.rand(12, 12) > 0.7).float()
    with torch.no_grad():
        feat = net.map_features(grid)
        ref = net(x, feat).numpy()
    one = one_scan_path(net)
    for i in range(5):
        np.testing.assert_allclose(one.logits(x[i].numpy(), feat.numpy()), ref[i], rtol=1e-5, atol=1e-5)
    with pytest.raises(TypeError, match="no one-scan path"):
        one_scan_path(torch.nn.Linear(2, 2))
    from localizers.neural.models import _NumpyStack

    with pytest.raises(TypeError, match="no numpy form for Sigmoid"):
        _NumpyStack(torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Sigmoid()))


def test_beliefs_are_valid_and_batch_matches_single(paper_ckpt, p10, p10_data):
    loc = localizers.make("neural", checkpoint=str(paper_ckpt))
    loc.reset(p10, SPEC)
    scans = p10_data.scans[:20]
    batch = loc.update_batch(scans)
    assert batch.shape == (20, 12, 12)
    np.testing.assert_allclose(batch.sum((1, 2)), 1.0, atol=1e-9)
    assert np.all(batch[:, p10.grid == 1] == 0)
    single = np.stack([loc.update(s) for s in scans])
    assert_same_to_rounding(single, batch, loc, scans)
    # one-shot: odometry is accepted and does not change the answer
    assert_same_to_rounding(loc.update(scans[0], odometry=(1.0, 0.0, 0.1)), batch[0], loc, scans[0])


def test_threads_option_applies_to_forward_passes_and_is_restored(paper_ckpt, p10, p10_data, monkeypatch):
    import localizers.neural.models as models
    from localizers.neural.localizer import torch_threads

    torch.set_num_threads(2)                                 # "torch's setting" for this test
    seen = []
    mm = models._mm                                          # update's one-scan path (one_scan_path)
    monkeypatch.setattr(models, "_mm", lambda x, w: (seen.append(torch.get_num_threads()), mm(x, w))[1])
    loc = NeuralLocalizer(paper_ckpt)                        # default: threads=1, batch_threads=None
    assert (loc.threads, loc.batch_threads) == (1, None)
    loc.model.register_forward_hook(lambda mod, inp, out: seen.append(torch.get_num_threads()))
    loc.reset(p10, SPEC)
    scans = p10_data.scans[:8]
    single = loc.update(scans[0])
    assert seen[-1] == 1 and torch.get_num_threads() == 2    # one thread inside update, restored after
    batch = loc.update_batch(scans)
    assert seen[-1] == 2 and torch.get_num_threads() == 2    # update_batch: torch's setting
    assert_same_to_rounding(single, batch[0], loc, scans[0])
    loc2 = NeuralLocalizer(paper_ckpt, threads=None, batch_threads=1)
    loc2.model.register_forward_hook(lambda mod, inp, out: seen.append(torch.get_num_threads()))
    loc2.reset(p10, SPEC)
    loc2.update(scans[0])
    assert seen[-1] == 2                                     # None: left alone
    loc2.update_batch(scans)
    assert seen[-1] == 1 and torch.get_num_threads() == 2
    # restored on errors too
    with pytest.raises(RuntimeError, match="boom"):
        with torch_threads(1):
            assert torch.get_num_threads() == 1
            raise RuntimeError("boom")
    assert torch.get_num_threads() == 2
    with pytest.raises(ValueError, match="scans"):
        loc.update_batch(np.zeros((2, 5)))
    assert torch.get_num_threads() == 2
    # bad values: clear errors, at construction
    for bad, exc in ((0, ValueError), (-2, ValueError), (1.5, TypeError), ("2", TypeError), (True, TypeError)):
        with pytest.raises(exc, match="threads must be"):
            NeuralLocalizer(paper_ckpt, threads=bad)
        with pytest.raises(exc, match="batch_threads must be"):
            NeuralLocalizer(paper_ckpt, batch_threads=bad)
    with pytest.raises(ValueError, match="threads must be"):
        with torch_threads(0):
            pass
    assert torch.get_num_threads() == 2
    assert localizers.make("neural", checkpoint=str(paper_ckpt), threads=None).threads is None


@pytest.mark.parametrize("ckpt", ["paper_ckpt", "polar_ckpt"])
def test_update_batch_runs_chunks_side_by_side(ckpt, request, p10, p10_data):
    """Chunks on the worker threads, one torch thread each: the same beliefs as one after the
    other in the calling thread, the caller's torch setting untouched, a worker's error raised
    in the caller, and a forked child gets workers of its own."""
    import multiprocessing
    import threading

    path = request.getfixturevalue(ckpt)
    scans = p10_data.scans[:30]                           # 5 chunks of 7 scans (the last 2)
    seq = NeuralLocalizer(path, batch_size=7, batch_threads=1)
    par = NeuralLocalizer(path, batch_size=7, batch_threads=2)
    for loc in (seq, par):
        loc.reset(p10, SPEC)
    seen = []
    # the polar network's inference path is not its forward(), but it encodes every scan
    target = par.model.scan_out if ckpt == "polar_ckpt" else par.model
    target.register_forward_hook(lambda mod, inp, out: seen.append(
        (threading.current_thread().name, torch.get_num_threads())))
    torch.set_num_threads(2)
    want = seq.update_batch(scans)
    got = par.update_batch(scans)
    # float32 rounding only: MKL's kernels may differ with the buffers' alignment
    assert_same_to_rounding(got, want, seq, scans)
    assert torch.get_num_threads() == 2
    assert len(seen) == 5 and all(name.startswith("beliefloc-neural") and n == 1 for name, n in seen)
    np.testing.assert_array_equal(par.belief, got[-1])
    # a short batch (one chunk) runs in the calling thread
    seen.clear()
    assert_same_to_rounding(par.update_batch(scans[:7]), want[:7], seq, scans[:7])
    assert [name for name, _ in seen] == [threading.current_thread().name]

    def boom(mod, inp, out):
        if threading.current_thread().name.startswith("beliefloc-neural"):
            raise RuntimeError("boom in a worker")
    hook = target.register_forward_hook(boom)
    with pytest.raises(RuntimeError, match="boom in a worker"):
        par.update_batch(scans)
    hook.remove()
    # a forked child inherits the pool object, not its threads: it must make its own
    if "fork" not in multiprocessing.get_all_start_methods():
        return                                            # no fork on this platform (Windows)
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    child = ctx.Process(target=lambda: q.put(par.update_batch(scans).sum(axis=(1, 2)).tolist()))
    child.start()
    child.join(60)
    if child.is_alive():
        child.kill()
    assert child.exitcode == 0, "the forked child hung or failed running update_batch"
    np.testing.assert_allclose(q.get(timeout=5), want.sum(axis=(1, 2)))


def test_training_resumes_exactly(tmp_path, p10_data):
    opts = TrainOptions(epochs=4, batch_size=64, progress=False, seed=2)
    straight = train_paper(p10_data, tmp_path / "a.pt", loss="mse", opts=opts)
    opts2 = TrainOptions(epochs=2, batch_size=64, progress=False, seed=2)
    train_paper(p10_data, tmp_path / "b.pt", loss="mse", opts=opts2)
    resumed = train_paper(p10_data, tmp_path / "b.pt", loss="mse", opts=opts, resume=True)
    assert resumed.epochs_run == 4
    assert [h["train_loss"] for h in resumed.history] == pytest.approx([h["train_loss"] for h in straight.history],
                                                                       rel=1e-5)
    with pytest.raises(ValueError, match="different settings"):
        train_paper(p10_data, tmp_path / "b.pt", loss="kl", opts=opts, resume=True)
    # other scans at the same poses: the fingerprint hashed the poses and maps only
    other = dataclasses.replace(p10_data, scans=p10_data.scans[::-1].copy())
    with pytest.raises(ValueError, match="different settings.*training"):
        train_paper(other, tmp_path / "b.pt", loss="mse", opts=opts, resume=True)
    assert last_path(tmp_path / "b.pt").is_file()


def _same_weights(a, b):
    sa, sb = (load_checkpoint(last_path(p))["state_dict"] for p in (a, b))
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_resumed_runs_end_with_the_uninterrupted_runs_weights(tmp_path, p10_data):
    """Bit for bit, for both networks: the paper network with dropout (torch's global RNG),
    rotation augmentation (the loop's generator) and a learning rate the plateau schedule
    halves every epoch (its state), the polar network (numpy's generator orders its blocks).
    The test above compares the loss history to 1e-5 and the paper network only: it passed
    with the polar run's generator or the schedule's state left out of the resume."""
    kw = dict(loss="mse", augment_rotations=True)
    opts = lambda epochs: TrainOptions(epochs=epochs, batch_size=64, lr=0.05, lr_patience=0,  # noqa: E731
                                       progress=False, seed=3)
    straight = train_paper(p10_data, tmp_path / "a.pt", opts=opts(4), **kw)
    train_paper(p10_data, tmp_path / "b.pt", opts=opts(2), **kw)
    resumed = train_paper(p10_data, tmp_path / "b.pt", opts=opts(4), resume=True, **kw)
    assert [h["lr"] for h in straight.history] == [h["lr"] for h in resumed.history] == [0.05, 0.025, 0.0125,
                                                                                         0.00625]
    assert _same_weights(tmp_path / "a.pt", tmp_path / "b.pt")
    fam, arch = _family_data(n_maps=5, per=16), {"channels": 4, "hidden": 16}
    popts = lambda epochs: TrainOptions(epochs=epochs, batch_size=8, lr=2e-3, val_fraction=0.2,  # noqa: E731
                                        progress=False, seed=1)
    train_polar(fam, tmp_path / "pa.pt", arch=arch, opts=popts(3))
    train_polar(fam, tmp_path / "pb.pt", arch=arch, opts=popts(1))
    train_polar(fam, tmp_path / "pb.pt", arch=arch, opts=popts(3), resume=True)
    assert _same_weights(tmp_path / "pa.pt", tmp_path / "pb.pt")


# ---------------------------------------------------------------------------- generalizing network
def test_polar_features_and_rotation_equivariance(polar_ckpt):
    m = builtin_map("paper-50x50")
    pf = polar_map_features(m.grid, 2.0, 10.0, 36, 2)
    assert pf.shape == (56, 56, 36, 20)
    assert np.all(pf[m.grid == 1] == 0)
    # a cell next to the west wall sees it in the west sector (angle pi) at proximity ~ 1 - 1/10
    r, c = 10, 3
    west = 35  # sector centred on -pi + 35.5 * 10deg = 175 deg
    assert pf[r, c, west, 0] == 1 and pf[r, c, west, 1] == pytest.approx(0.9, abs=0.02)
    loc = NeuralLocalizer(polar_ckpt)
    loc.reset(m, SPEC)
    scans = collect_samples(m, 8, seed=1).scans
    a = loc.update_batch(scans)
    sectors = loc.config["features"]["sectors"]
    b = loc.update_batch(np.roll(scans, SPEC.bins // sectors, axis=1))   # robot turned by exactly one sector
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-7)
    x = scan_sector_features(scans, 10.0, 36)
    assert x.shape == (8, 36, 40)


def test_polar_fast_probabilities_match_the_logsumexp_reference(polar_ckpt):
    """Inference sums exp(score) over headings in one pass; the reference is the training
    path: logsumexp over headings, then a softmax over the free cells."""
    m = builtin_map("paper-50x50")
    loc = NeuralLocalizer(polar_ckpt)
    loc.reset(m, SPEC)
    scans = collect_samples(m, 40, seed=3).scans
    scans[5] = -1.0                                      # no return at all: the flattest belief
    x = torch.as_tensor(scan_sector_features(scans, SPEC.max_range, loc.config["features"]["sectors"]))
    with torch.no_grad():
        ref = torch.softmax(loc.model(x, loc._map_spec["emb"]).double(), dim=1).numpy()
    full = np.zeros((len(scans), m.grid.size))
    full[:, m.grid.ravel() == 0] = ref
    got = loc.update_batch(scans)
    np.testing.assert_allclose(got.reshape(len(scans), -1), full, rtol=1e-4, atol=1e-9)
    assert_same_to_rounding(loc.update(scans[7]), got[7], loc, scans[7])


@pytest.mark.parametrize("sectors,kernel", [(8, 3), (9, 3), (12, 5)])
def test_circular_sector_convolution_matches_loops(sectors, kernel):
    """``_CircConv`` (padding and ``Conv1d``) and the one-scan numpy form of it (a gather and
    one product) against the sum written out with loops."""
    from localizers.neural.models import PolarOneScan, _CircConv

    torch.manual_seed(sectors)
    cc = _CircConv(5, kernel).double()
    x = torch.randn(2, 3, sectors, 5, dtype=torch.float64)                      # (..., A, C)
    w, b, p = cc.conv.weight.detach(), cc.conv.bias.detach(), kernel // 2
    ref = torch.empty_like(x)
    for lead in np.ndindex(*x.shape[:-2]):
        for t in range(sectors):
            y = b.clone()
            for j in range(kernel):
                y += w[:, :, j] @ x[lead][(t + j - p) % sectors]
            ref[lead][t] = x[lead][t] + torch.nn.functional.gelu(y)
    with torch.no_grad():
        np.testing.assert_allclose(cc(x).numpy(), ref.numpy(), rtol=1e-12, atol=1e-12)
    net = PolarNet(sectors, 4, 4, channels=2, hidden=5, scan_convs=1).eval()
    net.scan_ctx[0] = cc.float()
    flat, bias, neighbours = PolarOneScan(net).scan_ctx[0]
    h = x[0, 0].float().numpy()
    got = h + torch.nn.functional.gelu(torch.from_numpy(h[neighbours].reshape(sectors, -1)) @ flat
                                       + torch.from_numpy(bias)).numpy()
    np.testing.assert_allclose(got, ref[0, 0].numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("sectors", [8, 9, 12, 36])
def test_polar_spectral_scores_match_the_direct_correlation(sectors):
    """The inference path (the DFT form of the sector correlation for 8+ scans, the direct
    product for fewer) against softmax(logsumexp over ``heading_scores``), odd and even A."""
    torch.manual_seed(sectors)
    net = PolarNet(sectors, 2 * 720 // sectors, 20, channels=6, hidden=16).eval()
    with torch.no_grad():
        net.log_scale.fill_(1.5)                         # peaked scores, as after training
        emb = net.encode_map(torch.rand(300, sectors, 20))
        for n in (3, 20):                                # below and above PolarNet.SPECTRAL_FROM
            x = torch.rand(n, sectors, 2 * 720 // sectors)
            ref = torch.softmax(net(x, emb).double(), dim=1)
            got = net.probabilities(x, net.map_spectrum(emb)).double()
            assert got.shape == (n, 300)
            np.testing.assert_allclose(got.numpy(), ref.numpy(), rtol=1e-4, atol=1e-9)
        # the map-side product in passes of 3 scans (the last one shorter) gives the same beliefs
        # up to float32 rounding: BLAS may sum a (3, .) product in another order than a (20, .)
        # one (it does with MKL on AMD EPYC), which moves each score by a few ulps of the
        # largest score, and the normalisation by a few ulps of log(cells)
        x = torch.rand(20, sectors, 2 * 720 // sectors)
        whole = net.probabilities(x, net.map_spectrum(emb))
        net.MAP_PASS_BYTES = 3 * (2 * sectors + 2) * 300 * 4        # (R + A) x 3 scans x cells x float32
        passes = net.probabilities(x, net.map_spectrum(emb))
        ulps = np.finfo(np.float32).eps * (float(net(x, emb).abs().max()) + np.log(300))
        np.testing.assert_allclose(np.log(passes.numpy()), np.log(whole.numpy()), rtol=0, atol=4 * ulps)
        # the one-scan numpy path: same encoder output and same beliefs
        from localizers.neural.models import PolarOneScan

        one = PolarOneScan(net)
        np.testing.assert_allclose(one.encode(x[0].numpy()), (net.encode_scan(x[:1]) * net.log_scale.exp())[0].numpy(),
                                   rtol=1e-5, atol=1e-5)
        for i in (0, 7):
            mass = one.cell_mass(x[i].numpy(), net.map_spectrum(emb)).astype(np.float64)
            np.testing.assert_allclose(mass / mass.sum(), whole[i].double().numpy(), rtol=1e-4, atol=1e-9)
    # an inference function: callable with autograd on, on a spectrum that tracks gradients
    spec = net.map_spectrum(net.encode_map(torch.rand(300, sectors, 20)))
    assert spec["right"].requires_grad
    for n in (3, 20):
        got = net.probabilities(torch.rand(n, sectors, 2 * 720 // sectors), spec)
        assert got.shape == (n, 300) and not got.requires_grad
        np.testing.assert_allclose(got.sum(dim=1).numpy(), 1.0, rtol=1e-5)


def test_polar_any_map_size_and_refinement(polar_ckpt, p10):
    loc = NeuralLocalizer(polar_ckpt)
    for m in (builtin_map("paper-50x50"), MapFamily(size=(20, 30)).sample(np.random.default_rng(0))):
        loc.reset(m, SPEC)
        b = loc.update_batch(collect_samples(m, 4, seed=0).scans)
        assert b.shape == (4,) + m.shape and np.allclose(b.sum((1, 2)), 1)
    # 10 m cells are refined into 2 m cells internally, the belief comes back on 10 m cells
    loc.reset(p10, SPEC)
    b = loc.update_batch(collect_samples(p10, 4, seed=0).scans)
    assert b.shape == (4, 12, 12) and np.all(b[:, p10.grid == 1] == 0)


# ---------------------------------------------------------------------------- bad input
def test_bad_inputs_give_clear_errors(paper_ckpt, polar_ckpt, tmp_path, p10):
    loc = NeuralLocalizer(paper_ckpt)
    with pytest.raises(ValueError, match=r"paper network for a 12x12 map.*56x56"):
        loc.reset(builtin_map("paper-50x50"), SPEC)
    with pytest.raises(ValueError, match="bins"):
        loc.reset(p10, LidarSpec(bins=360))
    loc.reset(p10, SPEC)
    with pytest.raises(ValueError, match=r"shape \(720,\)"):
        loc.update(np.zeros(719))
    with pytest.raises(ValueError, match=r"shape \(N, 720\)"):
        loc.update_batch(np.zeros((3, 700)))
    bad = np.zeros((2, 720))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        loc.update_batch(bad)
    # checkpoints: corrupt, foreign, mismatched
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="not a readable"):
        NeuralLocalizer(tmp_path / "junk.pt")
    raw = tmp_path / "raw.pt"
    torch.save(PaperNet(720, 12, 12).state_dict(), raw)
    with pytest.raises(ValueError, match="not a beliefloc-neural checkpoint"):
        NeuralLocalizer(raw)
    obj = load_checkpoint(paper_ckpt)
    obj["config"]["architecture"]["height"] = 20          # config says 20 rows, weights are for 12
    del obj["path"]
    torch.save(obj, tmp_path / "mis.pt")
    with pytest.raises(ValueError, match="do not fit"):
        NeuralLocalizer(tmp_path / "mis.pt")
    data = paper_ckpt.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable"):
        NeuralLocalizer(tmp_path / "trunc.pt")
    with pytest.raises(FileNotFoundError):
        NeuralLocalizer(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="no shipped checkpoint named 'nope'"):
        NeuralLocalizer("nope")
    gen = NeuralLocalizer(polar_ckpt)
    with pytest.raises(ValueError, match="2.0 m cells"):
        gen.reset(OccupancyMap(np.pad(np.zeros((8, 8), np.uint8), 1, constant_values=1), cell_size=3.0), SPEC)
    with pytest.raises(ValueError, match="map family"):
        train_paper(_family_data(n_maps=2, per=4), tmp_path / "x.pt", opts=TrainOptions(epochs=1, progress=False))


def _set(*keys, value):
    """A change to a checkpoint dict: ``obj[keys[0]]...[keys[-1]] = value``."""
    def change(obj):
        for k in keys[:-1]:
            obj = obj[k]
        obj[keys[-1]] = value
    return change


@pytest.mark.skipif(not {"paper-10x10", "general"} <= set(shipped_names()), reason="weights not shipped yet")
@pytest.mark.parametrize("name, change, match", [
    ("paper-10x10", _set("config", "architecture", value="paper"), r"'architecture': architecture must be a dict with a 'kind'"),
    ("paper-10x10", _set("config", "architecture", "height", value="x"), r"'architecture': invalid paper"),
    ("paper-10x10", _set("config", "architecture", "bins", value=-1), r"'architecture': invalid paper"),
    ("paper-10x10", _set("config", "architecture", "kind", value="mlp"), r"unknown architecture kind 'mlp'"),
    ("paper-10x10", _set("config", "scan_norm", value=None), r"'scan_norm': scan normalization must be \{\"kind\""),
    ("paper-10x10", _set("config", "scan_norm", "scale", value=float("nan")), r"'scale' is nan; expected"),
    ("paper-10x10", _set("config", "scan_norm", "kind", value="log"), r"unknown scan normalization 'log'"),
    ("paper-10x10", _set("config", "lidar", value=None), r"'lidar' is None; expected a dict of LidarSpec"),
    ("paper-10x10", _set("config", "lidar", value={"bins": "x"}), r"'lidar' is not a valid LidarSpec.*bins"),
    ("paper-10x10", _set("config", "cell_size", value="ten"), r"'cell_size' is 'ten'; expected a number"),
    ("paper-10x10", _set("config", "cell_size", value=0.0), r"'cell_size' is 0.0; expected a number"),
    ("paper-10x10", _set("version", value="1"), r"version is '1'; expected an integer"),
    ("paper-10x10", lambda obj: obj.pop("version"), r"version is None; expected an integer"),   # were loaded
    ("paper-10x10", _set("version", value=0), r"version 0 was never written by this program; expected 1 to"),
    ("paper-10x10", _set("version", value=-3), r"version -3 was never written"),
    # these failed only at reset, with numpy's "invalid literal for int()" and no file name
    ("paper-10x10", _set("config", "map", "grid", value="x"), r"'map' 'grid' is str 'x'; expected"),
    ("paper-10x10", _set("config", "map", "grid", value=[["x"] * 12] * 12), r"'map' 'grid' is list \[\['x'"),
    ("paper-10x10", _set("config", "map", "grid", value=[[0, 2] * 6] * 12), r"12x12 grid with values other than 0"),
    ("paper-10x10", _set("config", "map", "grid", value=[0] * 12), r"'map' 'grid' is list \[0, 0"),
    ("paper-10x10", _set("config", "map", value="paper"), r"'map' is str 'paper'; expected a dict"),
    ("general", _set("config", "features", value=None), r"'features' is None; a polar network needs"),
    ("general", _set("config", "features", "sectors", value=12), r"'features'.*'sectors': 8 \(as its arch"),
    # trained at other sample points: the features were silently computed at this version's
    ("general", _set("config", "features", "offsets", value=[[0.0, 0.0]]), r"trained on map features sampled at"),
    ("general", _set("config", "features", "offsets", value="x"), r"trained on map features sampled at 'x'"),
    # a config that disagrees with its own network: torch's / numpy's shape errors at reset or update
    ("paper-10x10", _set("config", "lidar", "bins", value=360), r"takes 720-bin scans.*'lidar' has 360 bins"),
    ("general", _set("config", "lidar", "bins", value=360), r"takes 180 values per scan sector.*360 bins give 90"),
    ("general", _set("config", "lidar", "bins", value=724), r"724 bins give no whole number"),
    ("general", _set("config", "features", "sub", value=3), r"90 map features.*'sub' 3 gives 30"),
])
def test_malformed_checkpoint_configs_are_value_errors_naming_the_file(tmp_path, name, change, match):
    from localizers.neural.checkpoint import resolve_checkpoint

    obj = torch.load(resolve_checkpoint(name), map_location="cpu", weights_only=True)
    change(obj)
    path = tmp_path / f"bad-{name}.pt"
    torch.save(obj, path)
    with pytest.raises(ValueError, match=match) as err:
        localizers.make("neural", checkpoint=path)
    assert str(err.value).startswith(f"{path}: ")


@pytest.mark.skipif("paper-10x10" not in shipped_names(), reason="weights not shipped yet")
def test_checkpoint_weights_that_are_not_tensors_are_a_value_error_naming_the_file(tmp_path):
    from localizers.neural.checkpoint import resolve_checkpoint

    obj = torch.load(resolve_checkpoint("paper-10x10"), map_location="cpu", weights_only=True)
    obj["state_dict"] = {k: 1 for k in obj["state_dict"]}
    torch.save(obj, tmp_path / "ints.pt")
    with pytest.raises(ValueError, match=r"ints\.pt: state_dict entries \[.*\] are not tensors"):
        localizers.make("neural", checkpoint=tmp_path / "ints.pt")


def test_scan_norm_is_checked_before_use():
    from localizers.neural.features import normalize_scans, scan_norm_config

    np.testing.assert_array_equal(normalize_scans(np.array([[5.0, -1.0]]), scan_norm_config(10.0)), [[0.5, -1.0]])
    with pytest.raises(ValueError, match=r"'no_return' is None; expected"):
        normalize_scans(np.zeros((1, 2)), {"kind": "range_scale", "scale": 0.1})


# ---------------------------------------------------------------------------- shipped weights & CLI
@pytest.mark.skipif("paper-10x10" not in shipped_names(), reason="weights not shipped yet")
@pytest.mark.parametrize("device, match", [("bogus", "torch device"), ("cuda", "no CUDA")])
def test_bad_device_is_a_value_error(device, match):
    import torch

    if device == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match=match):      # were RuntimeError / AssertionError
        localizers.make("neural", device=device)


@pytest.mark.parametrize("device", ["mps", "meta", torch.device("meta"), "xla"])
def test_devices_it_does_not_run_on_are_a_value_error(paper_ckpt, device):
    # were a RuntimeError (mps) at construction, a NotImplementedError (meta) at the first update
    with pytest.raises(ValueError, match=r"device must be 'cpu' or 'cuda' .*, got "):
        NeuralLocalizer(paper_ckpt, device=device)


def test_a_cuda_device_the_machine_lacks_is_a_value_error(paper_ckpt):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA here (test_bad_device_is_a_value_error covers it)")
    n = torch.cuda.device_count()
    with pytest.raises(ValueError, match=rf"'cuda:{n}': this machine has {n} CUDA device"):
        NeuralLocalizer(paper_ckpt, device=f"cuda:{n}")


@pytest.mark.parametrize("bad, error", [(2.7, TypeError), ("8", TypeError), (True, TypeError), (0, ValueError),
                                        (-1, ValueError)])
def test_batch_size_must_be_a_positive_int(paper_ckpt, bad, error):
    # int() made 2.7 -> 2, "8" -> 8, True -> 1
    with pytest.raises(error, match=r"batch_size must be an integer"):
        NeuralLocalizer(paper_ckpt, batch_size=bad)
    assert NeuralLocalizer(paper_ckpt, batch_size=np.int64(8)).batch_size == 8


def test_checkpoint_that_is_not_a_name_or_a_file_says_so(tmp_path):
    with pytest.raises(TypeError, match=r"checkpoint must be a shipped name .* or the path of a \.pt file, "
                                        r"got NoneType None"):
        NeuralLocalizer(None)                       # was Path()'s "expected str, bytes or os.PathLike"
    with pytest.raises(ValueError, match=rf"checkpoint {re.escape(str(tmp_path))} is a directory"):
        NeuralLocalizer(tmp_path)                   # was "does not exist"


@pytest.mark.skipif(not {"paper-10x10", "general", "general-wide"} <= set(shipped_names()), reason="weights not shipped yet")
def test_shipped_checkpoints(p10):
    loc = localizers.make("neural")
    assert loc.arch == "paper" and loc.checkpoint_path.endswith("paper-10x10.pt")
    loc.reset(p10, SPEC)
    ds = collect_samples(p10, 200, seed=99)
    b = loc.update_batch(ds.scans)
    from beliefloc_gym.metrics import cell_error

    assert cell_error(b, ds.cells).mean() < 3.6          # better than uniform (about 3.6)
    gen = localizers.make("neural", checkpoint="general")
    assert gen.arch == "polar" and gen.cell_size == 2.0
    from beliefloc_gym.metrics import log_likelihood

    m = builtin_map("paper-50x50")                       # never seen in training
    d50 = collect_samples(m, 100, seed=99)
    wide = localizers.make("neural", checkpoint="general-wide")    # the 12-sector network
    assert wide.model.sectors == 12 and gen.model.sectors == 8
    for net in (gen, wide):
        net.reset(m, SPEC)
        ll = log_likelihood(net.update_batch(d50.scans), d50.cells, 1e-12).mean()
        assert ll > -np.log(m.n_free) + 2.5              # uniform: -log(2075) = -7.6
    from beliefloc_gym.metrics import top_k

    errs, uerrs, top1 = [], [], []
    rng = np.random.default_rng(12345)
    for _ in range(4):                                   # held-out generated maps
        g = MapFamily(size=(20, 30)).sample(rng)
        gen.reset(g, SPEC)
        dg = collect_samples(g, 50, seed=rng)
        b = gen.update_batch(dg.scans)
        errs.append(cell_error(b, dg.cells).mean())
        top1.append(top_k(b, dg.cells, 1).mean())
        uerrs.append(cell_error(np.broadcast_to(g.free_mask / g.n_free, b.shape), dg.cells).mean())
    assert np.mean(errs) < 0.75 * np.mean(uerrs) and np.mean(top1) > 0.3, (errs, uerrs, top1)
    for name in ("paper-10x10", "general", "general-wide"):
        cfg = load_checkpoint(name)["config"]
        assert "command" in cfg["training"] and cfg["weights_dtype"] == "float16"


@pytest.mark.skipif(not shipped_names(), reason="weights not shipped yet")
@pytest.mark.parametrize("name", shipped_names())
def test_shipped_networks_update_equals_update_batch_to_rounding(name):
    # their scores reach 20-160, where update and update_batch differed by up to 1.4e-4
    # relative, over the rtol of 1e-5 that the small fixtures met
    loc = localizers.make("neural", checkpoint=name)
    m = builtin_map(load_checkpoint(name)["config"].get("map", {}).get("name", "paper-50x50"))
    loc.reset(m, SPEC)
    scans = collect_samples(m, 12, seed=1).scans
    torch.set_num_threads(2)
    batch = loc.update_batch(scans)
    assert_same_to_rounding(np.stack([loc.update(s) for s in scans]), batch, loc, scans)


@pytest.mark.skipif(not shipped_names(), reason="weights not shipped yet")
def test_shipped_checkpoints_say_how_they_were_made():
    for name in shipped_names():
        cfg = load_checkpoint(name)["config"]
        assert cfg["training"]["command"].startswith("beliefloc collect"), name
        assert cfg["metrics"]["epoch"] >= 1 and np.isfinite(cfg["metrics"]["val_loss"]), name


def test_cli_train(tmp_path, p10):
    from beliefloc_gym.cli import main

    collect_samples(p10, 120, seed=4).save(tmp_path / "d.npz")
    out = tmp_path / "m.pt"
    rc = main(["train", "--data", str(tmp_path / "d.npz"), "--out", str(out), "--epochs", "2", "--no-progress",
               "--loss", "kl", "--half"])
    assert rc == 0
    cfg = load_checkpoint(out)["config"]
    assert cfg["training"]["loss"] == "kl" and cfg["weights_dtype"] == "float16"
    # the command main() was given, not the caller's sys.argv (pytest's, here): it recorded "beliefloc train "
    assert cfg["training"]["command"] == (f"beliefloc train --data {tmp_path / 'd.npz'} --out {out} --epochs 2 "
                                          "--no-progress --loss kl --half")
    assert main(["train", "--data", str(tmp_path / "missing.npz"), "--out", str(out)]) == 2
    # --resume without the resumable state started a new run (here with another seed) that
    # replaced the checkpoint at --out
    last_path(out).unlink()
    before = out.read_bytes()
    args = ["train", "--data", str(tmp_path / "d.npz"), "--out", str(out), "--epochs", "1", "--no-progress",
            "--seed", "7", "--resume"]
    assert main(args) == 2
    assert out.read_bytes() == before and not last_path(out).exists()
    assert main(args + ["--overwrite"]) == 0
    assert load_checkpoint(out)["config"]["training"]["seed"] == 7 and last_path(out).is_file()


def test_evaluation_helpers_paper_maps_and_heldout_maps():
    """``python -m localizers.neural.evaluate``: paper-map tables and held-out generated maps."""
    from localizers.neural.evaluate import evaluate_heldout, paper_tables

    res = paper_tables({"paper-10x10": ["uniform", "neural"]}, n=6, progress=False)
    rows = res["paper-10x10"]["summary"]
    assert set(rows) == {"uniform", "neural"} and rows["neural"]["n"] == 6
    assert rows["uniform"]["mean_log_likelihood"] == pytest.approx(np.log(1 / 83))
    held = evaluate_heldout(["uniform", "neural[checkpoint=general]"], n_maps=2, poses=3, seed=5,
                            family={"kinds": ["rooms"], "size": [16, 16], "cell_size": 2.0}, progress=False)
    assert held["meta"]["n_maps"] == 2 and held["summary"]["uniform"]["n"] == 6
    assert held["summary"]["neural[checkpoint=general]"]["mean_log_likelihood"] > \
        held["summary"]["uniform"]["mean_log_likelihood"]


@pytest.mark.parametrize("args, message", [
    (["-l", "nope", "--maps", "1"], "unknown localizer 'nope'"),
    (["-l", "uniform[foo=1]", "--maps", "1"], "unexpected keyword argument 'foo'"),
    (["-l", "uniform", "--maps", "1", "--exclude", "{tmp}/family_train"], "dataset {tmp}/family_train does not exist"),
    (["-l", "uniform", "--maps", "1", "--family-size", "3:2"], r"map family size must be \(lo, hi\)"),
])
def test_heldout_cli_errors_are_one_line_and_exit_2(tmp_path, capsys, args, message):
    from localizers.neural.evaluate import main

    assert main([a.format(tmp=tmp_path) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("python -m localizers.neural.evaluate: error: ")
    assert re.search(message.format(tmp=tmp_path), err)


@pytest.mark.parametrize("flag", ["--maps", "--poses", "--n", "--threads"])
def test_heldout_cli_rejects_counts_below_one(capsys, flag):
    from localizers.neural.evaluate import evaluate_heldout, main

    with pytest.raises(SystemExit) as exc:
        main(["-l", "uniform", flag, "0"])
    assert exc.value.code == 2
    assert f"argument {flag}: expected an integer >= 1, got '0'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="n_maps must be an integer >= 1"):
        evaluate_heldout(["uniform"], n_maps=0, progress=False)
    # scores are kept per label: two of one label were pooled into one row
    with pytest.raises(ValueError, match="more than one localizer labelled 'uniform'"):
        evaluate_heldout(["uniform", "uniform"], n_maps=1, poses=1, progress=False)


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_evaluation_seeds_are_checked_by_name(seed, capsys):
    # --paper --seed -1 was numpy's "expected non-negative integer", 1.5 and "3" numpy's
    # SeedSequence TypeError, True ran as seed 1
    from localizers.neural.evaluate import evaluate_heldout, main, paper_tables

    with pytest.raises(ValueError, match="seed must be an integer"):
        evaluate_heldout(["uniform"], n_maps=1, poses=1, seed=seed, progress=False)
    with pytest.raises(ValueError, match="seed must be an integer"):
        paper_tables({"paper-10x10": ["uniform"]}, n=1, seed=seed, progress=False)
    if seed == -1:
        assert main(["--paper", "-l", "uniform", "--n", "1", "--seed", "-1"]) == 2
        assert "error: seed must be an integer >= 0, got -1" in capsys.readouterr().err


def test_heldout_cli_threads_apply_to_its_run_only(tmp_path, monkeypatch):
    # main() set torch's thread count for the rest of the calling process
    import localizers.neural.evaluate as ev

    seen = []
    monkeypatch.setattr(ev, "evaluate_heldout", lambda *a, **k: seen.append(torch.get_num_threads()) or
                        {"meta": {}, "summary": {}})
    torch.set_num_threads(2)
    assert ev.main(["-l", "uniform", "--maps", "1", "--threads", "1"]) == 0
    assert seen == [1] and torch.get_num_threads() == 2


def test_update_batch_refuses_non_finite_beliefs(paper_ckpt, p10):
    loc = NeuralLocalizer(paper_ckpt, batch_size=4, batch_threads=2)
    loc.reset(p10, LidarSpec())
    with torch.no_grad():
        next(loc.model.parameters()).fill_(float("nan"))          # as diverged weights would be
    with pytest.raises(ValueError, match="NaN or inf"):
        loc.update_batch(np.full((9, 720), -1.0))


def test_pooled_batches_leave_the_thread_default_alone(paper_ckpt, p10):
    import threading

    def seen_by_a_new_thread() -> int:
        got = []
        t = threading.Thread(target=lambda: got.append(torch.get_num_threads()))
        t.start()
        t.join()
        return got[0]

    torch.set_num_threads(2)
    before = seen_by_a_new_thread()
    loc = NeuralLocalizer(paper_ckpt, batch_size=4, batch_threads=2)
    loc.reset(p10, LidarSpec())
    loc.update_batch(np.full((12, 720), -1.0))                  # three chunks on two workers
    assert torch.get_num_threads() == 2 and seen_by_a_new_thread() == before


def test_training_restores_torch_threads_and_rng(tmp_path, p10_data):
    torch.set_num_threads(2)
    state = torch.random.get_rng_state()
    train_paper(p10_data, tmp_path / "t.pt", opts=TrainOptions(epochs=1, batch_size=64, threads=1, progress=False))
    assert torch.get_num_threads() == 2
    assert torch.equal(torch.random.get_rng_state(), state)


@pytest.mark.parametrize("field, bad", [("threads", 0), ("threads", -1), ("patience", 0), ("lr_patience", -1),
                                        ("epochs", 0), ("batch_size", 1.5)])
def test_train_options_are_checked(field, bad):
    with pytest.raises(ValueError, match=f"{field} must be an integer"):
        dataclasses.replace(TrainOptions(), **{field: bad}).check()


@pytest.mark.parametrize("field, bad", [
    ("lr_factor", -1.0), ("lr_factor", 0.0), ("lr_factor", 1.0), ("lr_factor", float("nan")),
    ("min_lr", -1.0), ("min_lr", float("nan")), ("min_lr", float("inf")),
    ("max_minutes", -1.0), ("max_minutes", 0.0), ("max_minutes", float("nan")), ("max_minutes", float("inf")),
    ("weight_decay", -1.0), ("weight_decay", float("inf")),
    ("seed", -1), ("seed", 2**64), ("seed", 1.5), ("lr_factor", "0.5"),
])
def test_train_schedule_time_limit_and_seed_are_checked(field, bad):
    # a negative lr_factor made the LR negative at the first plateau; the rest ran or failed unnamed
    with pytest.raises(ValueError, match=f"{field} must be"):
        TrainOptions(**{field: bad})
    opts = TrainOptions()
    setattr(opts, field, bad)                         # changed after construction: check() still refuses
    with pytest.raises(ValueError, match=f"{field} must be"):
        opts.check()


@pytest.mark.parametrize("field, bad", [("lr", "1e-3"), ("lr", True), ("lr", 0.0), ("lr", float("inf")),
                                        ("val_fraction", "0.1"), ("val_fraction", None), ("val_fraction", 1.0),
                                        ("val_fraction", float("nan"))])
def test_train_options_lr_and_val_fraction_are_checked_by_name(field, bad):
    # "1e-3" and None were TypeErrors naming no field ("'>' not supported between instances of
    # 'str' and 'int'"); True trained with lr 1.0
    with pytest.raises(ValueError, match=f"{field} must be a"):
        TrainOptions(**{field: bad})


@pytest.mark.parametrize("option, bad, match", [
    ("dropout", float("nan"), "dropout must be a finite number in [0.0, 1.0), got nan"),  # torch: at the 1st step
    ("dropout", 1.0, "dropout must be a finite number in [0.0, 1.0), got 1.0"),
    ("dropout", "0.1", "dropout must be a number, got str '0.1'"),
    ("label_smoothing", "0.05", "label_smoothing must be a number, got str"),
    ("mask_occupied", "no", "mask_occupied must be True or False, got str 'no'"),           # was True
    ("augment_rotations", 1, "augment_rotations must be True or False, got int 1"),
])
def test_paper_training_options_are_checked_before_training(tmp_path, p10_data, option, bad, match):
    out = tmp_path / "x.pt"
    with pytest.raises(ValueError, match=re.escape(match)):
        train_paper(p10_data, out, opts=TrainOptions(epochs=1, progress=False), **{option: bad})
    assert not out.exists() and not last_path(out).exists()


def test_train_options_accept_the_edges_of_their_ranges():
    TrainOptions(min_lr=0.0, lr_factor=0.99, max_minutes=None, seed=0, weight_decay=0.0)
    TrainOptions(max_minutes=1e-3, seed=2**64 - 1, lr_factor=1e-3)


@pytest.mark.parametrize("arch, maps_per_batch, error, match", [
    ({"sectors": 0}, 8, ValueError, r"sectors must be an integer >= 1, got 0"),       # was ZeroDivisionError
    ({"sectors": -8}, 8, ValueError, r"sectors must be an integer >= 1, got -8"),     # was torch RuntimeError
    ({"sectors": 7}, 8, ValueError, r"sectors must divide the 720 scan bins"),
    ({"sectors": 8.0}, 8, TypeError, r"sectors must be an integer, got float"),
    ({"sub": 0}, 8, ValueError, r"sub must be an integer >= 1, got 0"),               # was numpy's reshape
    ({"sub": -1}, 8, ValueError, r"sub must be an integer >= 1, got -1"),
    ({"channels": 0}, 8, ValueError, r"channels must be an integer >= 1, got 0"),     # was trained
    ({"hidden": 0}, 8, ValueError, r"hidden must be an integer >= 1, got 0"),
    ({"scan_convs": -1}, 8, ValueError, r"scan_convs must be an integer >= 0, got -1"),  # was trained
    ({"hidden": True}, 8, TypeError, r"hidden must be an integer, got bool"),
    ({"sector": 8}, 8, ValueError, r"unknown polar architecture option\(s\) \['sector'\]"),
    ({}, 0, ValueError, r"maps_per_batch must be an integer >= 1, got 0"),           # was ZeroDivisionError
    ({}, 2.5, TypeError, r"maps_per_batch must be an integer, got float"),
])
def test_polar_architecture_is_checked_before_training(tmp_path, arch, maps_per_batch, error, match):
    out = tmp_path / "x.pt"
    with pytest.raises(error, match=match):
        train_polar(_family_data(n_maps=2, per=4), out, arch=arch, maps_per_batch=maps_per_batch,
                    opts=TrainOptions(epochs=1, batch_size=4, progress=False))
    assert not out.exists() and not last_path(out).exists()


def test_smallest_polar_architecture_trains_and_localizes(tmp_path, p10):
    # the lower ends of the checked ranges are real networks: one sector, no convolutions
    out = tmp_path / "tiny.pt"
    with pytest.warns(UserWarning, match="without a held-out set"):
        train_polar(_family_data(n_maps=2, per=8), out, maps_per_batch=1,
                    arch={"sectors": 1, "sub": 1, "channels": 1, "hidden": 1, "scan_convs": 0},
                    opts=TrainOptions(epochs=1, batch_size=4, val_fraction=0.0, progress=False))
    loc = NeuralLocalizer(out)
    grid = np.pad(np.zeros((6, 7), np.uint8), 1, constant_values=1)
    loc.reset(OccupancyMap(grid, cell_size=2.0), SPEC)
    b = loc.update_batch(np.full((3, 720), 4.0))
    assert b.shape == (3, 8, 9) and np.allclose(b.sum(axis=(1, 2)), 1.0)
    assert_same_to_rounding(loc.update(np.full(720, 4.0)), b[0], loc, np.full(720, 4.0))


def test_polar_map_features_drop_returns_below_min_range():
    grid = np.ones((5, 9), np.uint8)
    grid[1:-1, 1:-1] = 0                                       # a corridor 3 cells high
    near = polar_map_features(grid, 1.0, 10.0, 8, 1)
    far_only = polar_map_features(grid, 1.0, 10.0, 8, 1, min_range=2.5)
    hit_near, hit_far = near[2, 4, :, 0::2], far_only[2, 4, :, 0::2]
    # from the centre cell the side walls are 1.5 m away: hits without min_range, none with it
    assert hit_near.sum() > hit_far.sum()
    assert np.all(hit_far <= hit_near)


def test_validation_of_a_diverged_network_scores_nan_instead_of_raising():
    from localizers.neural.training import _cell_errors

    bel = np.full((3, 4, 5), 1.0 / 20)
    bel[1] = np.nan
    errs = _cell_errors(bel, np.array([[1, 2], [0, 0], [3, 4]]))
    assert np.isnan(errs[1]) and np.isfinite(errs[[0, 2]]).all()


@pytest.mark.skipif("general" not in set(shipped_names()), reason="weights not shipped yet")
def test_a_map_whose_refined_features_outgrow_memory_is_refused():
    # 3x3 cells of 2000 m refine to 3000x3000 cells of 2 m: the map features asked for 24 GiB
    # (a MemoryError) before this check.
    loc = localizers.make("neural", checkpoint="general")
    cs = 1000 * loc.cell_size
    huge = OccupancyMap(np.pad(np.zeros((1, 1), np.uint8), 1, constant_values=1), cs)
    with pytest.raises(ValueError, match="GiB"):
        loc.reset(huge, LidarSpec())
    assert loc.reset(builtin_map("paper-50x50"), LidarSpec()).shape == (56, 56)


def test_paper_cli_uses_its_seed_and_localizers_and_refuses_the_other_modes_options(tmp_path, capsys):
    # --paper ignored --seed and -l, and took --maps, --exclude ... without a word.
    from localizers.neural.evaluate import main

    assert main(["--paper", "-l", "uniform", "--n", "4", "--seed", "5", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "paper.json").read_text())
    assert set(res) == {"paper-10x10", "paper-50x50"}
    for table in res.values():
        assert table["meta"] == {"n": 4, "seed": 5} and list(table["summary"]) == ["uniform"]
    for args, flag in ((["--paper", "--maps", "3"], "--maps"), (["--paper", "--exclude", "x"], "--exclude"),
                       (["-l", "uniform", "--n", "5"], "--n")):
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 2
        assert f"{flag} applies only" in capsys.readouterr().err


def test_validation_is_held_out_or_says_it_is_not(tmp_path, p10):
    # A one-map dataset made train_polar validate on its training map without a word (the
    # val_* metrics, early stopping and the kept checkpoint were training-set choices).
    import warnings

    def note(out):
        return load_checkpoint(out)["config"]["training"]["validation"]

    opts = TrainOptions(epochs=1, batch_size=8, val_fraction=0.25, progress=False)
    arch = {"channels": 2, "hidden": 4}
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # a held-out set of either kind: no warning
        train_polar(_family_data(n_maps=4, per=8), tmp_path / "maps.pt", arch=arch, opts=opts)
        train_polar(_family_data(n_maps=1, per=16), tmp_path / "one.pt", arch=arch, opts=opts)
        train_paper(collect_samples(p10, 40, seed=1), tmp_path / "paper.pt", opts=opts)
    assert note(tmp_path / "maps.pt") == "held-out maps"
    assert load_checkpoint(tmp_path / "maps.pt")["config"]["training"]["val_maps"] == 1
    assert note(tmp_path / "one.pt") == "held-out samples of the one map"
    assert note(tmp_path / "paper.pt") == "held-out samples"
    no_val = TrainOptions(epochs=1, batch_size=8, val_fraction=0.0, progress=False)
    with pytest.warns(UserWarning, match="val_\\* metrics.*computed on the training data"):
        train_polar(_family_data(n_maps=1, per=16), tmp_path / "none.pt", arch=arch, opts=no_val)
    assert note(tmp_path / "none.pt") == "the training data (no held-out set)"
    with pytest.raises(ValueError, match="no training samples left"):
        train_polar(_family_data(n_maps=1, per=1), tmp_path / "x.pt", arch=arch, opts=opts)


def test_inference_feeds_the_map_features_training_fed(polar_ckpt, monkeypatch):
    # Training rounds the polar map features to uint8 steps; inference fed the unrounded ones
    # (a train/serve skew that moved single beliefs by up to 0.006).
    from localizers.neural.training import _PolarData

    ds = _family_data(n_maps=1, per=8, seed=11)
    loc = NeuralLocalizer(polar_ckpt)
    feats = loc.config["features"]
    seen = []
    encode = loc.model.encode_map
    monkeypatch.setattr(loc.model, "encode_map", lambda pf: seen.append(pf.clone()) or encode(pf))
    loc.reset(OccupancyMap(ds.grids[0], cell_size=ds.cell_size, origin=tuple(ds.origins[0])), ds.spec)
    trained_on = _PolarData(ds, feats["sectors"], feats["sub"], progress=False).map_feats(0)
    assert len(seen) == 1 and seen[0].dtype == torch.float32
    assert torch.equal(seen[0], trained_on)
    assert len(torch.unique(trained_on)) <= 256


def test_resuming_a_run_from_before_the_full_fingerprint_says_so(tmp_path, p10_data):
    opts = TrainOptions(epochs=1, batch_size=64, progress=False, seed=2)
    train_paper(p10_data, tmp_path / "o.pt", opts=opts)
    last = last_path(tmp_path / "o.pt")
    obj = torch.load(last, map_location="cpu", weights_only=False)
    obj["config"]["training"]["dataset"] = {"n": len(p10_data), "n_maps": 1, "sha1": "0123456789abcdef"}
    torch.save(obj, last)
    with pytest.raises(ValueError, match="started by an earlier version.*start the run again"):
        train_paper(p10_data, tmp_path / "o.pt", opts=TrainOptions(epochs=2, batch_size=64, progress=False, seed=2),
                    resume=True)


def test_paper_beliefs_do_not_depend_on_the_scans_memory_layout(p10, p10_data):
    # A Fortran-ordered batch (e.g. the transpose of a (bins, N) array) went to torch as a
    # strided tensor, whose products round differently: the same scans moved beliefs by 5e-8.
    loc = NeuralLocalizer("paper-10x10", device="cpu", batch_threads=2)
    loc.reset(p10, SPEC)
    scans = p10_data.scans[:6]
    assert np.array_equal(loc.update_batch(np.asfortranarray(scans)), loc.update_batch(scans))


def test_map_mismatch_warning_points_at_the_callers_reset(p10):
    loc = NeuralLocalizer("paper-10x10", device="cpu")
    g = p10.grid.copy()
    g[1:5, 3:7] = 1
    with pytest.warns(UserWarning, match="differs from the map") as rec:
        loc.reset(OccupancyMap(g, cell_size=p10.cell_size), SPEC)
    assert rec[0].filename == __file__
