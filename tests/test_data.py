"""Datasets: collection (single map, map family), the on-disk format and its validator."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

from beliefloc_gym import LidarSpec, builtin_map
from beliefloc_gym.data import (CollectConfig, MapFamily, collect, collect_samples, load_dataset,
                                save_shard, simulate_scans)
from beliefloc_gym.data.format import MANIFEST
from beliefloc_gym.lidar import GridRaycaster, LidarSensor

SPEC = LidarSpec()


def _map_cfg(m, n=300, chunk=128, seed=3, **kw):
    return CollectConfig(n=n, lidar=SPEC.to_dict(), seed=seed, chunk_size=chunk,
                         map={"name": m.name, "grid": m.grid.tolist(), "cell_size": m.cell_size,
                              "origin": list(m.origin)}, **kw)


def test_batched_scans_equal_the_sensor():
    m = builtin_map("paper-50x50")
    ds = collect_samples(m, 64, seed=1)
    sensor = LidarSensor(SPEC, GridRaycaster(m))
    for pose, scan in zip(ds.poses, ds.scans):
        np.testing.assert_array_equal(sensor.scan(tuple(pose)), scan)
    # noisy specs go pose by pose through the sensor with the given rng
    noisy = LidarSpec(noise_std=0.05, dropout=0.1)
    a = simulate_scans(GridRaycaster(m), ds.poses[:8], noisy, np.random.default_rng(0))
    b = simulate_scans(GridRaycaster(m), ds.poses[:8], noisy, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, ds.scans[:8])


@pytest.mark.parametrize("kw, error, match", [
    ({"n": -5}, ValueError, r"n \(number of samples\) must be"),                   # was "negative dimensions are not allowed"
    ({"n": 2.5}, TypeError, r"n \(number of samples\) must be"),
    ({"n": True}, TypeError, r"n \(number of samples\) must be"),
    ({"seed": -1}, ValueError, "seed must be"),      # was "expected non-negative integer"
    ({"seed": True}, TypeError, "seed must be"),             # was seed 1
    ({"seed": 1.5}, TypeError, "seed must be"),
    ({"robot_radius": "2"}, TypeError, "robot_radius must be"),   # was 2.0 m
])
def test_collect_samples_names_a_bad_argument(kw, error, match):
    with pytest.raises(error, match=match):
        collect_samples(builtin_map("paper-10x10"), **{"n": 3, **kw})


def test_collect_samples_takes_every_seed_numpy_takes():
    m = builtin_map("paper-10x10")
    want = collect_samples(m, 3, seed=7)
    for seed in (np.random.SeedSequence(7), np.random.PCG64(7), np.random.default_rng(7)):
        np.testing.assert_array_equal(collect_samples(m, 3, seed=seed).poses, want.poses)


def test_a_map_family_dict_without_its_keys_is_a_value_error():
    # was a bare KeyError, e.g. from localizers.neural.evaluate.evaluate_heldout(family=...)
    with pytest.raises(ValueError, match=r"lacks size, cell_size"):
        MapFamily.from_dict({"kinds": ["rooms"]})
    with pytest.raises(ValueError, match=r"lacks kinds, size, cell_size"):
        MapFamily.from_dict("rooms")


def test_poses_follow_the_paper_rule_on_paper_10x10():
    m = builtin_map("paper-10x10")
    ds = collect_samples(m, 400, seed=0)
    assert ds.meta["robot_radius"] == pytest.approx(2.0)   # 2 m from obstacle faces
    occ = m.grid
    for x, y, th in ds.poses:
        assert -np.pi < th <= np.pi
        r, c = m.cell_of(x, y)
        assert occ[r, c] == 0
        # 2 m clearance from every occupied cell face
        for rr in range(r - 1, r + 2):
            for cc in range(c - 1, c + 2):
                if occ[rr, cc]:
                    dx = max(cc * 10 - x, 0, x - (cc + 1) * 10)
                    dy = max(rr * 10 - y, 0, y - (rr + 1) * 10)
                    assert np.hypot(dx, dy) >= 2.0 - 1e-9
    np.testing.assert_array_equal(ds.cells, m.cells_of(ds.poses[:, :2]))
    # empty scans are stored as all -1 (about a third on this map)
    empty = (ds.scans == -1).all(axis=1).mean()
    assert 0.15 < empty < 0.5


def test_round_trip_single_file_and_determinism(tmp_path):
    m = builtin_map("paper-10x10")
    cfg = _map_cfg(m)
    p1 = collect(tmp_path / "a.npz", cfg, workers=1, progress=False)
    p2 = collect(tmp_path / "b.npz", cfg, workers=2, progress=False)
    a, b = load_dataset(p1), load_dataset(p2)
    assert len(a) == 300 and a.n_maps == 1 and a.map == m
    assert a.scans.dtype == np.float32 and a.scans.shape == (300, 720) and a.poses.shape == (300, 3)
    assert a.spec == SPEC and a.cell_size == 10.0
    np.testing.assert_array_equal(a.scans, b.scans)          # workers do not change the data
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not (tmp_path / "a.npz.parts").exists()
    # the scans are the simulator's for the stored poses
    sensor = LidarSensor(SPEC, GridRaycaster(m))
    np.testing.assert_array_equal(sensor.scan(tuple(a.poses[17])), a.scans[17])
    # save / load of an in-memory dataset
    ds = collect_samples(m, 50, seed=5)
    ds.save(tmp_path / "mem.npz")
    back = load_dataset(tmp_path / "mem.npz")
    np.testing.assert_array_equal(back.scans, ds.scans)
    np.testing.assert_array_equal(back.cells, ds.cells)
    assert back.map == m


def test_existing_output_needs_overwrite(tmp_path):
    m = builtin_map("paper-10x10")
    collect(tmp_path / "a.npz", _map_cfg(m, n=50), workers=1, progress=False)
    with pytest.raises(ValueError, match="overwrite"):
        collect(tmp_path / "a.npz", _map_cfg(m, n=50), workers=1, progress=False)


@pytest.mark.parametrize("key, value, match", [
    ("map_index", lambda a: a["map_index"].astype(np.float64), "map_index must hold integers"),  # was IndexError
    ("cells", lambda a: a["cells"].astype(np.float64) + 0.25, "cells must hold integers"),
    ("poses", lambda a: a["poses"].astype(str), "poses must hold real numbers"),                # was TypeError
    ("poses", lambda a: a["poses"].astype(np.complex128), "poses must hold real numbers"),      # was TypeError
    ("origins", lambda a: a["origins"].astype(str), "origins must hold real numbers"),          # was TypeError
    ("cell_size", lambda a: np.array([10.0, 10.0]), r"cell_size must be a single number"),      # was TypeError
    ("cell_size", lambda a: np.array("10"), "cell_size must hold a real number"),               # was accepted
    ("meta", lambda a: np.asarray(json.dumps({**json.loads(str(a["meta"])), "version": "1"})),
     "version must be an integer"),                                                              # was int("1")
    ("meta", lambda a: np.asarray(json.dumps({**json.loads(str(a["meta"])), "version": [1]})),
     "version must be an integer"),                                                              # was TypeError
])
def test_a_shard_of_wrong_dtypes_is_a_clear_error_and_resume_recollects_it(tmp_path, key, value, match):
    m = builtin_map("paper-10x10")
    cfg = CollectConfig(n=40, lidar=LidarSpec(bins=16).to_dict(), seed=1, chunk_size=20,
                        map={"name": m.name, "grid": m.grid.tolist(), "cell_size": m.cell_size,
                             "origin": list(m.origin)})
    out = collect(tmp_path / "d", cfg, workers=1, progress=False)
    good = load_dataset(out)
    shard = out / "shard_000001.npz"
    with np.load(shard) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[key] = value(arrays)
    np.savez(shard, **arrays)
    with pytest.raises(ValueError, match=rf"shard_000001.npz: .*{match}"):
        load_dataset(out)
    (out / MANIFEST).unlink()                      # an interrupted collection, resumed
    collect(out, cfg, workers=1, resume=True, progress=False)
    again = load_dataset(out)
    np.testing.assert_array_equal(again.poses, good.poses)
    np.testing.assert_array_equal(again.scans, good.scans)


def _two_shard_folder(tmp_path):
    m = builtin_map("paper-10x10")
    cfg = CollectConfig(n=40, lidar=LidarSpec(bins=16).to_dict(), seed=1, chunk_size=20,
                        map={"name": m.name, "grid": m.grid.tolist(), "cell_size": m.cell_size,
                             "origin": list(m.origin)})
    out = collect(tmp_path / "d", cfg, workers=1, progress=False)
    return cfg, out, load_dataset(out)


def test_a_shard_of_another_size_than_the_manifest_states_is_refused_and_resume_recollects_it(tmp_path):
    # a valid shard of 15 samples where the manifest states 20 loaded as a 35-sample dataset
    cfg, out, good = _two_shard_folder(tmp_path)
    shard = out / "shard_000001.npz"
    with np.load(shard) as z:
        arrays = {k: z[k][:15] if k in ("scans", "poses", "cells", "map_index") else z[k] for k in z.files}
    np.savez(shard, **arrays)
    with pytest.raises(ValueError, match=rf"{MANIFEST}: states 20 samples for shard_000001.npz, which holds 15"):
        load_dataset(out)
    collect(out, cfg, workers=1, resume=True, progress=False)   # the manifest is still there
    again = load_dataset(out)
    np.testing.assert_array_equal(again.poses, good.poses)
    np.testing.assert_array_equal(again.scans, good.scans)


@pytest.mark.parametrize("edit, match", [
    ({"counts": [20, 25], "n": 45}, r"states 25 samples for shard_000001.npz, which holds 20"),
    ({"n": 50}, r"n is 50 but the shards' counts add up to 40"),
    ({"counts": [20], "n": 20}, r"counts must be a list of one sample count per shard \(2 shards\), got \[20\]"),
    ({"counts": None}, r"counts must be a list of one sample count per shard \(2 shards\), got None"),
    ({"counts": ["20", 20]}, r"counts\[0\] \(samples in shard_000000.npz\) must be an integer, got str"),
    ({"counts": [-1, 41]}, r"counts\[0\] \(samples in shard_000000.npz\) must be an integer >= 0, got -1"),
    ({"n": 40.0}, r"n \(total samples\) must be an integer, got float"),
    ({"shards": [0, 1]}, r"shards must be a list of file names, got \[0, 1\]"),            # was TypeError
    ({"version": 2}, r"format version 2 is newer than this reader \(1\)"),
    ({"version": "1"}, r"manifest version must be an integer, got str"),
])
def test_a_manifest_that_misstates_its_shards_is_refused_and_resume_rewrites_it(tmp_path, edit, match):
    cfg, out, good = _two_shard_folder(tmp_path)
    man = json.loads((out / MANIFEST).read_text())
    (out / MANIFEST).write_text(json.dumps({**man, **edit}))
    with pytest.raises(ValueError, match=rf"{MANIFEST}: {match}"):
        load_dataset(out)
    collect(out, cfg, workers=1, resume=True, progress=False)
    assert json.loads((out / MANIFEST).read_text()) == man
    np.testing.assert_array_equal(load_dataset(out).scans, good.scans)


def test_resume_after_interruption(tmp_path):
    m = builtin_map("paper-50x50")
    cfg = _map_cfg(m, n=500, chunk=100)
    full = load_dataset(collect(tmp_path / "full", cfg, workers=1, progress=False))
    out = tmp_path / "part"
    collect(out, cfg, workers=1, progress=False)
    # simulate an interruption: no manifest, one shard missing, one truncated
    (out / MANIFEST).unlink()
    (out / "shard_000002.npz").unlink()
    (out / "shard_000004.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="resume"):
        load_dataset(out)
    with pytest.raises(ValueError, match="--resume"):
        collect(out, cfg, workers=1, progress=False)
    with pytest.raises(ValueError, match="different settings"):
        collect(out, _map_cfg(m, n=500, chunk=100, seed=4), workers=1, resume=True, progress=False)
    collect(out, cfg, workers=2, resume=True, progress=False)
    res = load_dataset(out)
    np.testing.assert_array_equal(res.scans, full.scans)
    np.testing.assert_array_equal(res.poses, full.poses)


def test_resume_removes_the_temp_files_of_killed_workers(tmp_path):
    # Ctrl-C terminates the workers (SIGTERM: no clean-up runs), as does the OOM killer: a
    # shard being written stays behind as its temp file; the resumed dataset must not keep it
    m = builtin_map("paper-10x10")
    cfg = _map_cfg(m, n=60, chunk=20)
    out = collect(tmp_path / "d", cfg, workers=1, progress=False)
    (out / MANIFEST).unlink()
    (out / "shard_000001.npz").unlink()
    stale = [out / ".shard_000001.npz.k2x9q_1a.tmp", out / ".collect.json.abcd1234.tmp"]
    for p in stale:
        p.write_bytes(b"half a shard")
    (out / ".notes.tmp").write_text("mine")            # not the collection's: kept
    collect(out, cfg, workers=1, resume=True, progress=False)
    assert sorted(p.name for p in out.iterdir()) == [".notes.tmp", "collect.json", MANIFEST] + [
        f"shard_{k:06d}.npz" for k in range(3)]
    assert len(load_dataset(out)) == 60


@pytest.mark.parametrize("field, bad", [("seed", -1), ("seed", 1.5), ("n", True), ("n", 0), ("chunk_size", "64"),
                                        ("samples_per_map", 0), ("robot_radius", float("nan")),
                                        ("robot_radius", "0.5")])
def test_collect_config_names_the_bad_field(tmp_path, field, bad):
    # seed=-1 was numpy's "expected non-negative integer", n=True one sample, chunk_size="64"
    # a str/int comparison error
    cfg = _map_cfg(builtin_map("paper-10x10"), n=10)
    setattr(cfg, field, bad)
    with pytest.raises(ValueError, match=field):
        collect(tmp_path / "c.npz", cfg, progress=False)


@pytest.mark.parametrize("workers", [0, -2, 1.5])
def test_collect_refuses_a_worker_count_below_one(tmp_path, workers):
    # 0 silently meant one per core and -2 one process
    with pytest.raises((ValueError, TypeError), match="workers"):
        collect(tmp_path / "c.npz", _map_cfg(builtin_map("paper-10x10"), n=10), workers=workers, progress=False)
    assert not (tmp_path / "c.npz").exists()


def test_ctrl_c_stops_a_multi_worker_collection_and_resume_completes_it(tmp_path):
    """Ctrl-C reaches the whole process group. Workers of the old process pool, interrupted
    too, left it locked: the command hung in 5 of 10 tries. Now it exits at once (code 130).
    The child gets SIGINT's default disposition: a suite run as a background job of a
    non-interactive shell inherits SIGINT ignored, and a process started so rightly keeps
    ignoring Ctrl-C (the test then saw the collection finish, exit code 0)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "beliefloc_gym.cli", "collect", "--map", "paper-50x50", "-n", "200000",
           "--bins", "72", "--chunk-size", "2000", "--out", str(out), "--seed", "5", "--no-progress", "--workers", "2"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while not any(out.glob("shard_*.npz")) and time.time() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("collect did not exit within 60 s of Ctrl-C")
    assert proc.returncode == 130 and "interrupted" in err, err
    assert "Traceback" not in err, err
    done = len(list(out.glob("shard_*.npz")))
    assert 0 < done < 100
    cfg = CollectConfig(n=200000, lidar=LidarSpec(bins=72).to_dict(), seed=5, chunk_size=2000,
                        map=_map_cfg(builtin_map("paper-50x50"), n=1, chunk=1, seed=5).map)
    res = load_dataset(collect(out, cfg, workers=2, resume=True, progress=False))
    assert len(res) == 200000
    first = load_dataset(collect(tmp_path / "ref.npz", CollectConfig(**{**cfg.__dict__, "n": 4000}),
                                 workers=1, progress=False))
    np.testing.assert_array_equal(res.scans[:4000], first.scans)


_GOOD_MAP = {"name": "m", "grid": [[1, 1, 1], [1, 0, 1], [1, 1, 1]], "cell_size": 1.0, "origin": [0, 0]}
_GOOD_FAMILY = {"kinds": ["rooms"], "size": [12, 12], "cell_size": 2.0}


@pytest.mark.parametrize("source, bad, match", [
    ("map", {k: v for k, v in _GOOD_MAP.items() if k != "cell_size"}, "keys"),   # was KeyError
    ("map", "paper-10x10", "mapping"),                                             # was TypeError
    ("map", {**_GOOD_MAP, "grid": [[1, 1], [1, 1]]}, "no free cell"),
    ("map", {**_GOOD_MAP, "grid": [[0, 1.7]]}, "binary"),                          # was read as [[0, 1]]
    ("map", {**_GOOD_MAP, "grid": [[0, -1]]}, "binary"),                           # was OverflowError
    ("map", {**_GOOD_MAP, "cell_size": "0.5"}, "cell_size"),                       # was 0.5
    ("family", {k: v for k, v in _GOOD_FAMILY.items() if k != "size"}, "keys"),    # was KeyError
    ("family", {**_GOOD_FAMILY, "size": [8, 10]}, "size"),
    ("family", {**_GOOD_FAMILY, "size": [12.7, 14]}, "size"),                      # was (12, 14)
    ("family", {**_GOOD_FAMILY, "size": [12, 13, 14]}, "size"),                    # was "too many values"
    ("family", {**_GOOD_FAMILY, "kinds": ["castles"]}, "kinds"),
    ("family", {**_GOOD_FAMILY, "cell_size": "2"}, "cell_size"),                   # was 2.0
])
def test_a_bad_map_or_family_is_refused_before_anything_is_written(tmp_path, source, bad, match):
    # they failed in the first chunk, after collect.json was written: the corrected command
    # was then refused ("already holds a (partial) collection", or "different settings")
    good = {"map": _GOOD_MAP, "family": _GOOD_FAMILY}[source]
    kw = {} if source == "map" else {"samples_per_map": 8}
    cfg = CollectConfig(n=8, lidar=LidarSpec(bins=16).to_dict(), chunk_size=8, **{source: bad}, **kw)
    with pytest.raises(ValueError, match=match):
        cfg.validate()
    with pytest.raises(ValueError, match=match):
        collect(tmp_path / "d", cfg, workers=1, progress=False)
    assert not (tmp_path / "d").exists()
    fixed = CollectConfig(n=8, lidar=LidarSpec(bins=16).to_dict(), chunk_size=8, **{source: good}, **kw)
    assert len(load_dataset(collect(tmp_path / "d", fixed, workers=1, progress=False))) == 8


@pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(),
                    reason="the patched chunk function reaches the workers by fork")
@pytest.mark.parametrize("how", ["dies", "raises"])
def test_a_failing_worker_ends_the_collection_with_an_error(tmp_path, monkeypatch, how):
    """A worker killed (OOM killer) or raising: an error at once, not a wait (a
    multiprocessing.Pool drops the dead worker's task and waits forever)."""
    import os
    import signal
    import time

    C = importlib.import_module("beliefloc_gym.data.collect")     # the module, not the function
    orig = C._run_chunk

    def failing(cfg_json, k, path, compress):
        if k == 1:
            if how == "dies":
                os.kill(os.getpid(), signal.SIGKILL)
            raise ValueError("chunk 1 is broken")
        return orig(cfg_json, k, path, compress)

    monkeypatch.setattr(C, "_run_chunk", failing)
    t0 = time.time()
    want = (ChildProcessError, "worker died") if how == "dies" else (ValueError, "chunk 1 is broken")
    with pytest.raises(want[0], match=want[1]):
        collect(tmp_path / "c", _map_cfg(builtin_map("paper-10x10"), n=300, chunk=100), workers=2, progress=False)
    assert time.time() - t0 < 30


def test_a_worker_that_cannot_start_is_reported_as_such(tmp_path, monkeypatch):
    """The second worker fails to start (out of processes, a spawn error): its error
    reaches the caller and the first worker is stopped (joining the unstarted one raised
    an AssertionError that hid it)."""
    import multiprocessing as mp

    C = importlib.import_module("beliefloc_gym.data.collect")
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    started = []

    class Flaky(ctx.Process):
        def start(self):
            if started:
                raise OSError("no more processes")
            started.append(self)
            super().start()

    class Ctx:
        Queue = ctx.Queue
        Process = Flaky

    monkeypatch.setattr(C.mp, "get_context", lambda method=None: Ctx)
    with pytest.raises(OSError, match="no more processes"):
        collect(tmp_path / "c", _map_cfg(builtin_map("paper-10x10"), n=300, chunk=100), workers=2, progress=False)
    assert started and not started[0].is_alive()


def test_a_family_of_several_shapes_cannot_go_into_one_npz(tmp_path):
    fam = MapFamily(size=(16, 24), cell_size=2.0)
    cfg = CollectConfig(n=256, lidar=SPEC.to_dict(), seed=9, chunk_size=64, family=fam.to_dict(),
                        samples_per_map=32)
    with pytest.raises(ValueError, match="give a folder"):        # it failed after collecting it all
        collect(tmp_path / "f.npz", cfg, workers=1, progress=False)
    assert not list(tmp_path.iterdir())


def test_a_manifest_that_is_not_an_object_is_a_clear_error(tmp_path):
    (tmp_path / MANIFEST).write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a .* manifest"):         # was AttributeError
        load_dataset(tmp_path)


def test_family_collection(tmp_path):
    fam = MapFamily(size=(16, 24), cell_size=2.0)
    cfg = CollectConfig(n=256, lidar=SPEC.to_dict(), seed=9, chunk_size=128, family=fam.to_dict(),
                        samples_per_map=32)
    ds = load_dataset(collect(tmp_path / "fam", cfg, workers=2, progress=False))
    assert len(ds) == 256 and ds.n_maps == 8
    assert all(16 <= s <= 24 for g in ds.grids for s in g.shape)
    np.testing.assert_array_equal(np.bincount(ds.map_index), [32] * 8)
    for k in (0, 5):
        mk = ds.occupancy_map(k)
        assert mk.cell_size == 2.0
        i = int(np.flatnonzero(ds.map_index == k)[0])
        sensor = LidarSensor(SPEC, GridRaycaster(mk))
        np.testing.assert_array_equal(sensor.scan(tuple(ds.poses[i])), ds.scans[i])
    with pytest.raises(ValueError, match="map family"):
        ds.map
    with pytest.raises(ValueError, match="multiple"):
        CollectConfig(n=100, lidar=SPEC.to_dict(), chunk_size=100, family=fam.to_dict(),
                      samples_per_map=32).validate()


def _shard(tmp_path, **over):
    m = builtin_map("paper-10x10")
    ds = collect_samples(m, 20, seed=0)
    a = dict(scans=ds.scans, poses=ds.poses, cells=ds.cells, grids=m.grid, cell_size=10.0, spec=SPEC)
    a.update(over)
    return save_shard(tmp_path / "x.npz", **a)


def test_bad_datasets_give_clear_errors(tmp_path):
    m = builtin_map("paper-10x10")
    ds = collect_samples(m, 20, seed=0)
    with pytest.raises(ValueError, match=r"scans must have shape \(N, 720\)"):
        _shard(tmp_path, scans=ds.scans[:, :700])
    nan = ds.scans.copy()
    nan[3, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        _shard(tmp_path, scans=nan)
    with pytest.raises(ValueError, match=r"poses must have shape \(20, 3\)"):
        _shard(tmp_path, poses=ds.poses[:, :2])
    wrong = ds.cells.copy()
    wrong[0, 0] += 1
    with pytest.raises(ValueError, match="cells do not match poses"):
        _shard(tmp_path, cells=wrong)
    with pytest.raises(ValueError, match="ranges in"):
        _shard(tmp_path, scans=np.where(ds.scans > 0, ds.scans * 3, ds.scans).astype(np.float32))
    # files tampered with after writing are caught by the loader
    p = _shard(tmp_path)
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["scans"] = arrays["scans"].copy()
    arrays["scans"][0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(ValueError, match="nan.npz.*NaN"):
        load_dataset(tmp_path / "nan.npz")
    arrays["scans"] = arrays["scans"][:, :10]
    np.savez(tmp_path / "shape.npz", **arrays)
    with pytest.raises(ValueError, match="shape"):
        load_dataset(tmp_path / "shape.npz")
    del arrays["meta"]
    np.savez(tmp_path / "nometa.npz", **arrays)
    with pytest.raises(ValueError, match="missing"):
        load_dataset(tmp_path / "nometa.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not an .npz archive; expected a dataset"):
        load_dataset(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        load_dataset(tmp_path / "missing.npz")


def test_cli_collect(tmp_path, capsys):
    from beliefloc_gym.cli import main

    out = tmp_path / "c.npz"
    rc = main(["collect", "--map", "paper-10x10", "-n", "200", "--chunk-size", "64", "--out", str(out),
               "--no-progress", "--workers", "1"])
    assert rc == 0
    ds = load_dataset(out)
    assert len(ds) == 200 and ds.map == builtin_map("paper-10x10")
    rc = main(["collect", "--family", "rooms,maze", "--family-size", "14:18", "-n", "64",
               "--samples-per-map", "16", "--out", str(tmp_path / "f"), "--no-progress", "--workers", "1"])
    assert rc == 0
    f = load_dataset(tmp_path / "f")
    assert f.n_maps == 4 and set(f.map_names) <= {"rooms", "maze"}
    assert main(["collect", "--family", "castles", "-n", "10", "--out", str(tmp_path / "g")]) == 2
    meta = json.loads((tmp_path / "f" / MANIFEST).read_text())
    assert meta["n"] == 64


def test_cli_collect_rate_counts_only_this_runs_samples(tmp_path, capsys):
    # A resumed collection divided every sample by this run's time: 184,826 samples/s.
    from beliefloc_gym.cli import main

    args = ["collect", "--map", "paper-10x10", "-n", "200", "--chunk-size", "64", "--out", str(tmp_path / "r"),
            "--no-progress", "--workers", "1"]
    assert main(args) == 0
    assert "collected 200 samples in" in capsys.readouterr().out
    (tmp_path / "r" / "shard_000000.npz").unlink()
    assert main(args + ["--resume"]) == 0
    text = capsys.readouterr().out
    assert "(136 samples) already done" in text and "collected 64 samples in" in text
    assert f"{tmp_path / 'r'}: 200 samples" in text
    assert main(args + ["--resume"]) == 0
    assert "collected 0 samples in" in capsys.readouterr().out


def test_overwrite_deletes_only_a_collection(tmp_path, capsys):
    from beliefloc_gym.cli import main

    m = builtin_map("paper-10x10")
    cfg = _map_cfg(m, n=20, chunk=10)
    precious = tmp_path / "precious"
    (precious / "sub").mkdir(parents=True)
    (precious / "notes.txt").write_text("important")
    assert main(["collect", "--map", "paper-10x10", "-n", "10", "--out", str(precious), "--overwrite",
                 "--no-progress", "--workers", "1"]) == 2
    assert "holds no collection" in capsys.readouterr().err
    assert (precious / "notes.txt").read_text() == "important" and (precious / "sub").is_dir()
    # nor is a file that --out names, nor a foreign folder where the .npz parts would go
    note = tmp_path / "notes"
    note.write_text("important")
    with pytest.raises(ValueError, match="not a folder"):
        collect(note, cfg, workers=1, overwrite=True, progress=False)
    assert note.read_text() == "important"
    (tmp_path / "d.npz.parts").mkdir()
    (tmp_path / "d.npz.parts" / "keep.txt").write_text("x")
    with pytest.raises(ValueError, match="holds no collection"):
        collect(tmp_path / "d.npz", cfg, workers=1, overwrite=True, progress=False)
    assert (tmp_path / "d.npz.parts" / "keep.txt").exists()
    # a manifest.json of something else does not make a folder a collection
    web = tmp_path / "web"
    web.mkdir()
    (web / "manifest.json").write_text('{"name": "my web app"}')
    (web / "part_1.npz").write_bytes(b"mine")
    with pytest.raises(ValueError, match="holds no collection"):
        collect(web, cfg, workers=1, overwrite=True, progress=False)
    assert (web / "manifest.json").read_text() == '{"name": "my web app"}' and (web / "part_1.npz").exists()
    # a collection is replaced, but a file of the user's inside it survives
    out = tmp_path / "coll"
    collect(out, _map_cfg(m, n=30, chunk=10), workers=1, progress=False)
    (out / "README.txt").write_text("mine")
    (out / "part_000001.npz").write_bytes(b"mine too")   # a folder collection has no part_ files
    collect(out, cfg, workers=1, overwrite=True, progress=False)
    assert (out / "README.txt").read_text() == "mine" and (out / "part_000001.npz").exists()
    assert len(load_dataset(out)) == 20 and not (out / "shard_000002.npz").exists()


def test_interrupted_overwrite_keeps_the_old_file_and_resumes(tmp_path, monkeypatch):
    collect_mod = importlib.import_module("beliefloc_gym.data.collect")  # the package's collect() shadows it

    m = builtin_map("paper-10x10")
    out = tmp_path / "a.npz"
    old_cfg, new_cfg = _map_cfg(m, n=30, chunk=10, seed=1), _map_cfg(m, n=30, chunk=10, seed=2)
    old = load_dataset(collect(out, old_cfg, workers=1, progress=False))
    real, ran = collect_mod._run_chunk, []

    def interrupted(cfg_json, k, path, compress):
        if k == 2:
            raise KeyboardInterrupt
        ran.append(k)
        return real(cfg_json, k, path, compress)

    monkeypatch.setattr(collect_mod, "_run_chunk", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collect(out, new_cfg, workers=1, overwrite=True, progress=False)
    np.testing.assert_array_equal(load_dataset(out).scans, old.scans)  # the old dataset is still there
    with pytest.raises(ValueError, match="different settings"):
        collect(out, new_cfg, workers=1, resume=True, progress=False)
    monkeypatch.setattr(collect_mod, "_run_chunk", lambda *a: (ran.append(a[1]), real(*a))[1])
    collect(out, new_cfg, workers=1, resume=True, overwrite=True, progress=False)
    assert ran == [0, 1, 2]  # the replacement went on where it stopped
    fresh = load_dataset(collect(tmp_path / "fresh.npz", new_cfg, workers=1, progress=False))
    np.testing.assert_array_equal(load_dataset(out).scans, fresh.scans)
    assert not (tmp_path / "a.npz.parts").exists()


def test_resume_of_a_saved_single_file_is_done(tmp_path):
    collect_mod = importlib.import_module("beliefloc_gym.data.collect")  # the package's collect() shadows it

    m = builtin_map("paper-10x10")
    cfg = _map_cfg(m, n=20, chunk=10)
    out = tmp_path / "a.npz"
    before = load_dataset(collect(out, cfg, workers=1, progress=False))
    # as if killed after the final save but before the parts were removed
    parts = tmp_path / "a.npz.parts"
    parts.mkdir()
    (parts / "collect.json").write_text(cfg.to_json())
    collect_mod._run_chunk(cfg.to_json(), 0, str(parts / "part_000000.npz"), False)
    said = []
    assert collect(out, cfg, workers=1, resume=True, progress=False, log=said.append) == out
    assert any("already complete" in s for s in said) and not parts.exists()
    np.testing.assert_array_equal(load_dataset(out).poses, before.poses)
    with pytest.raises(ValueError, match="complete dataset made with different settings"):
        collect(out, _map_cfg(m, n=20, chunk=10, seed=9), workers=1, resume=True, progress=False)


def test_pose_density_is_a_collection_setting_and_old_configs_resume(tmp_path):
    import json

    from beliefloc_gym.data.collect import CONFIG_FILE

    m = builtin_map("paper-10x10")
    area = CollectConfig(**{**_map_cfg(m, n=40, chunk=20).__dict__, "pose_density": "area"})
    with pytest.raises(ValueError, match="pose_density must be one of"):
        CollectConfig(**{**area.__dict__, "pose_density": "disc"}).validate()
    a = load_dataset(collect(tmp_path / "a", area, workers=1, progress=False))
    c = load_dataset(collect(tmp_path / "c", _map_cfg(m, n=40, chunk=20), workers=1, progress=False))
    assert not np.array_equal(a.poses, c.poses)
    # a collection written before the setting existed resumes as "cell", its default
    part = tmp_path / "old"
    collect(part, _map_cfg(m, n=40, chunk=20), workers=1, progress=False)
    cfg_path = part / CONFIG_FILE
    stored = json.loads(cfg_path.read_text())
    del stored["pose_density"]
    cfg_path.write_text(json.dumps(stored))
    (part / "shard_000001.npz").unlink()
    again = load_dataset(collect(part, _map_cfg(m, n=40, chunk=20), workers=1, resume=True, progress=False))
    np.testing.assert_array_equal(again.poses, c.poses)
    with pytest.raises(ValueError, match="pose_density"):
        collect(part, area, workers=1, resume=True, progress=False)


def test_cli_collect_pose_density(tmp_path, capsys):
    from beliefloc_gym.cli import main

    out = tmp_path / "a.npz"
    assert main(["collect", "--map", "paper-10x10", "-n", "20", "--out", str(out), "--no-progress",
                 "--workers", "1", "--pose-density", "area"]) == 0
    assert load_dataset(out).meta["config"]["pose_density"] == "area"
    with pytest.raises(SystemExit):
        main(["collect", "--map", "paper-10x10", "-n", "20", "--out", str(tmp_path / "b.npz"),
              "--pose-density", "volume"])
    assert "invalid choice: 'volume'" in capsys.readouterr().err


def test_a_refused_part_leaves_no_temporary_manifest(tmp_path, monkeypatch):
    collect_module = importlib.import_module("beliefloc_gym.data.collect")   # the name is also a function
    load_dataset_parts = collect_module.load_dataset_parts

    def refuse(folder):
        raise ValueError("a damaged part")
    monkeypatch.setattr(collect_module, "load_dataset", refuse)
    with pytest.raises(ValueError, match="a damaged part"):
        load_dataset_parts(tmp_path, ["part_000000.npz"], [10])
    assert not (tmp_path / MANIFEST).exists()           # stayed behind, with counts of 0


def test_the_parts_of_a_single_file_collection_are_checked_against_their_counts(tmp_path):
    # the temporary manifest stated 0 samples for every part, so no count could be checked
    collect_module = importlib.import_module("beliefloc_gym.data.collect")   # the name is also a function
    cfg = _map_cfg(builtin_map("paper-10x10"), n=20, chunk=10)
    collect_module._run_chunk(cfg.to_json(), 0, str(tmp_path / "part_000000.npz"), False)
    assert len(collect_module.load_dataset_parts(tmp_path, ["part_000000.npz"], [10])) == 10
    with pytest.raises(ValueError, match=r"states 12 samples for part_000000.npz, which holds 10"):
        collect_module.load_dataset_parts(tmp_path, ["part_000000.npz"], [12])
    assert not (tmp_path / MANIFEST).exists()
