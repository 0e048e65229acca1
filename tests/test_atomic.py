"""beliefloc_gym.atomic: the one temp-file + rename writer (shards, manifests, checkpoints, results)."""

import os
import stat

import numpy as np
import pytest

from beliefloc_gym import LidarSpec
from beliefloc_gym.atomic import atomic_write, atomic_write_json, atomic_write_text


def _umask_mode() -> int:
    old = os.umask(0)
    os.umask(old)
    return 0o666 & ~old


def test_writes_text_json_and_binary_with_normal_permissions(tmp_path):
    p = atomic_write_text(tmp_path / "sub" / "a.md", "héllo\n")          # parent created
    assert p.read_bytes() == "héllo\n".encode("utf-8")
    assert stat.S_IMODE(p.stat().st_mode) == _umask_mode()               # not mkstemp's 0600
    j = atomic_write_json(tmp_path / "a.json", {"x": np.float32(1.5), "a": np.arange(2), "p": tmp_path})
    assert '"x": 1.5' in j.read_text() and "[\n    0," in j.read_text()
    b = atomic_write(tmp_path / "a.npz", lambda f: np.savez(f, v=np.arange(3)))
    assert np.load(b)["v"].tolist() == [0, 1, 2]
    assert stat.S_IMODE(b.stat().st_mode) == _umask_mode()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.json", "a.npz", "sub"]   # no temp files


def test_failure_leaves_the_old_file_and_no_temp_file(tmp_path):
    p = atomic_write_text(tmp_path / "r.md", "old\n")

    def boom(f):
        f.write(b"half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        atomic_write(p, boom)
    assert p.read_text() == "old\n" and [x.name for x in tmp_path.iterdir()] == ["r.md"]


def test_bad_arguments():
    with pytest.raises(ValueError, match="mode"):
        atomic_write("x", lambda f: None, mode="a")
    with pytest.raises(TypeError, match="str"):
        atomic_write_text("x", b"bytes")


def test_data_format_uses_the_shared_writer(tmp_path):
    from beliefloc_gym.data import format as fmt

    assert fmt.atomic_write_text is atomic_write_text                   # re-exported, one implementation
    spec = LidarSpec(bins=8)
    p = fmt.save_shard(tmp_path / "s.npz", scans=np.full((2, 8), -1.0), poses=np.full((2, 3), 1.5),
                       cells=np.ones((2, 2)), grids=np.pad(np.zeros((2, 2), np.uint8), 1, constant_values=1),
                       cell_size=1.0, spec=spec)
    assert stat.S_IMODE(p.stat().st_mode) == _umask_mode()
    assert fmt.read_shard(p)["scans"].shape == (2, 8)
    assert [x.name for x in tmp_path.iterdir()] == ["s.npz"]
