"""`beliefloc demo`: writes rendered PNG frames, reports errors with a non-zero status."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from beliefloc_gym.cli import main


def test_demo_writes_frames(tmp_path, capsys):
    out = tmp_path / "frames"
    assert main(["demo", "--out", str(out), "--steps", "3"]) == 0
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 4  # one per step plus the final state
    frames = []
    for p in pngs:
        with Image.open(p) as img:
            assert img.format == "PNG"
            frames.append(np.asarray(img.convert("RGB")))
    assert all(f.shape == frames[0].shape and f.shape[0] > 0 for f in frames)
    # the robot is kidnapped every step: consecutive frames differ
    assert all(not np.array_equal(a, b) for a, b in zip(frames, frames[1:]))
    assert not list(out.glob("*.tmp")), "no half-written files left behind"
    printed = capsys.readouterr().out
    assert str(out.resolve()) in printed


def test_demo_is_reproducible(tmp_path):
    for sub in ("a", "b"):
        assert main(["demo", "--out", str(tmp_path / sub), "--steps", "2", "--seed", "4"]) == 0
    for name in ("frame_000.png", "frame_002.png"):
        with Image.open(tmp_path / "a" / name) as a, Image.open(tmp_path / "b" / name) as b:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_demo_random_walk_and_other_map(tmp_path):
    out = tmp_path / "rw"
    assert main(["demo", "--out", str(out), "--steps", "2", "--motion", "random_walk",
                 "--map", "paper-50x50"]) == 0
    assert len(list(out.glob("*.png"))) == 3


def test_demo_bad_map_name(tmp_path, capsys):
    code = main(["demo", "--out", str(tmp_path / "x"), "--steps", "1", "--map", "no-such-map"])
    assert code != 0
    err = capsys.readouterr().err
    assert "error" in err and "no-such-map" in err
    assert not list((tmp_path / "x").glob("*.png"))


def test_demo_bad_steps(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--steps", "0"]) != 0
    assert "steps" in capsys.readouterr().err


def test_demo_negative_seed_is_a_one_line_error(tmp_path, capsys):
    # was gymnasium's error.Error traceback
    assert main(["demo", "--out", str(tmp_path / "x"), "--steps", "1", "--seed", "-1"]) == 2
    err = capsys.readouterr().err
    assert err == "beliefloc demo: error: --seed must be an integer >= 0, got -1\n"
    assert not (tmp_path / "x").exists()


def test_demo_bad_argument_exits_with_usage_error(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--out", str(tmp_path), "--motion", "fly"])
    assert exc.value.code != 0


def test_demo_runs_the_steps_asked_for_beyond_the_env_limit(tmp_path, capsys):
    # the registered 100-step truncation ended a --steps 500 demo at 100 without a word
    assert main(["demo", "--out", str(tmp_path), "--steps", "102"]) == 0
    assert len(list(tmp_path.glob("frame_*.png"))) == 103


def test_demo_takes_a_localizer_spec_as_evaluate_does(tmp_path, capsys):
    # was "unknown localizer 'markov[mode=beam,headings=8]': ... brackets is the command line's
    # syntax", and the neural error's advice for paper-50x50 (neural[checkpoint=general]) too
    for spec in ("markov[mode=beam,headings=8]", "neural[checkpoint=general]"):
        out = tmp_path / spec
        assert main(["demo", "--out", str(out), "--steps", "1", "--map", "paper-50x50", "--localizer", spec]) == 0
        assert len(list(out.glob("frame_*.png"))) == 2
    assert "error" not in capsys.readouterr().err


def test_demo_rerun_leaves_only_its_own_frames(tmp_path, capsys):
    # a shorter demo into the same folder left the longer one's later frames beside its own
    (tmp_path / "notes.png").write_bytes(b"mine")
    assert main(["demo", "--out", str(tmp_path), "--steps", "4"]) == 0
    assert main(["demo", "--out", str(tmp_path), "--steps", "1", "--seed", "3"]) == 0
    assert sorted(p.name for p in tmp_path.glob("frame_*.png")) == ["frame_000.png", "frame_001.png"]
    assert (tmp_path / "notes.png").read_bytes() == b"mine"
    assert "2 frames written" in capsys.readouterr().out
