"""The evaluation harness: episodes, runner, reports, external data and `beliefloc evaluate`."""

import json
import sys
import textwrap
import zlib

import numpy as np
import pytest

import localizers
from beliefloc_gym import LidarSpec, builtin_map, scan_from_points
from beliefloc_gym.cli import main
from beliefloc_gym.evaluation import (LocalizerRun, oneshot_episode, parse_localizer_spec,
                                      run_localizer, trajectory_episode)
from beliefloc_gym.evaluation.external import (convert_airsim, load_episode, load_point_clouds,
                                               save_point_clouds)
from beliefloc_gym.lidar import GridRaycaster
from beliefloc_gym.world import relative_motion


class Oracle(localizers.Localizer):
    """Cheats: knows the episode's true cells (to check the scoring end to end)."""

    name = "oracle"

    def __init__(self, cells):
        super().__init__()
        self.cells = list(map(tuple, cells))
        self.i = 0

    def _reset(self, occupancy_map, spec):
        self.i = 0
        return occupancy_map.free_mask.astype(float)

    def _update(self, scan, odometry):
        b = np.zeros(self.map.shape)
        b[self.cells[self.i]] = 1.0
        self.i += 1
        return b


def test_oneshot_episode_is_seeded_and_consistent():
    a = oneshot_episode(n=30, seed=7)
    b = oneshot_episode(n=30, seed=7)
    c = oneshot_episode(n=30, seed=8)
    np.testing.assert_array_equal(a.scans, b.scans)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses, c.poses)
    m = a.map
    for (x, y, _), cell in zip(a.poses, a.cells):
        assert tuple(cell) == m.cell_of(x, y) and m.is_free(*cell)
    assert np.all(a.odometry == 0)


def test_trajectory_episode_odometry_matches_motion_without_noise():
    ep = trajectory_episode(n=25, seed=3, odometry_noise={"trans_per_m": 0, "rot_per_rad": 0, "rot_per_m": 0})
    for i in range(1, len(ep)):
        np.testing.assert_allclose(ep.odometry[i], relative_motion(ep.poses[i - 1], ep.poses[i]), atol=1e-4)
    steps = np.hypot(*np.diff(ep.poses[:, :2], axis=0).T)
    assert steps.max() < 0.5 * 1.5 * ep.map.cell_size + 1e-6  # no teleports along a walk


def test_runner_scores_an_oracle_perfectly_and_uniform_as_expected():
    ep = oneshot_episode(n=40, seed=1)
    run = run_localizer(Oracle(ep.cells), ep, progress=False, keep=[0, 5])
    s = run.summary()
    assert s["mean_cell_error"] == 0 and s["top1"] == 1 and s["mean_log_likelihood"] == 0
    assert set(run.beliefs) == {0, 5}
    u = run_localizer(localizers.make("uniform"), ep, progress=False).summary()
    n_free = ep.map.n_free
    assert u["top1"] == pytest.approx(1 / n_free)
    assert u["top5"] == pytest.approx(5 / n_free)
    assert u["mean_log_likelihood"] == pytest.approx(-np.log(n_free))
    assert u["mean_entropy"] == pytest.approx(np.log(n_free))
    assert u["updates_per_second"] > 0


def test_run_json_round_trip():
    ep = oneshot_episode(n=10, seed=2)
    run = run_localizer(localizers.make("uniform"), ep, progress=False)
    back = LocalizerRun.from_json(json.loads(json.dumps(run.to_json())))
    assert back.summary() == pytest.approx(run.summary())
    with pytest.raises(ValueError, match="not a saved LocalizerRun"):
        LocalizerRun.from_json({"label": "x"})


@pytest.mark.parametrize("spec, expected", [
    ("uniform", ("uniform", {})),
    ("markov[mode=beam,headings=16]", ("markov", {"mode": "beam", "headings": 16})),
    ("pkg.mod:Cls[alpha=0.5, flag=true]", ("pkg.mod:Cls", {"alpha": 0.5, "flag": True})),
])
def test_parse_localizer_spec(spec, expected):
    assert parse_localizer_spec(spec) == expected


@pytest.mark.parametrize("bad", ["", "markov[mode=beam", "markov]", "markov[beam]",
                                 "markov[headings=8,sigma=0.3,headings=16]"])   # the last one won
def test_parse_localizer_spec_errors(bad):
    with pytest.raises(ValueError):
        parse_localizer_spec(bad)


def test_parse_localizer_spec_reads_exponent_floats():
    assert parse_localizer_spec("markov[p_rand=1e-3,sigma=5e-1,mode=beam,x=nan]")[1] == \
        {"p_rand": 0.001, "sigma": 0.5, "mode": "beam", "x": "nan"}


class _DuckTyped:
    """A localizer without the Localizer base class (no output checks of its own)."""

    def __init__(self, answer):
        self.answer = answer

    def reset(self, m, spec):
        self.shape = m.shape

    def update(self, scan, odometry=None):
        return self.answer(self.shape)


@pytest.mark.parametrize("answer, match", [
    (lambda s: np.full(s, np.nan), "cannot be scored"),
    (lambda s: np.zeros(s), "cannot be scored"),
    (lambda s: -np.ones(s), "cannot be scored"),
    (lambda s: 1.0, r"shape \(\) at step 0"),
    (lambda s: np.ones(s[1]), "at step 0"),
    # numpy's assignment into the scoring buffer dropped the imaginary part / parsed the text
    (lambda s: np.ones(s) * (1 + 1j), "numeric belief.*complex"),
    (lambda s: np.full(s, "1"), "numeric belief"),
])
def test_runner_refuses_beliefs_it_cannot_score(answer, match):
    ep = oneshot_episode("paper-10x10", n=5, seed=0)
    with pytest.raises((ValueError, TypeError), match=match):
        run_localizer(_DuckTyped(answer), ep, label="duck", progress=False)


class _Varied:
    """A duck-typed localizer whose beliefs differ from step to step (random, seeded by the
    scan), returned as ``as_type`` of them: float64 arrays take the runner's fast path,
    float32 arrays and nested lists its checked one."""

    def __init__(self, as_type=lambda b: b):
        self.as_type = as_type

    def reset(self, m, spec):
        self.shape = m.shape

    def update(self, scan, odometry=None):
        rng = np.random.default_rng(zlib.crc32(np.asarray(scan).tobytes()))   # hash() is salted per process
        b = rng.random(self.shape) ** 8
        b[rng.random(self.shape) < 0.3] = 0.0
        return self.as_type(b.astype(np.float32).astype(np.float64))


def test_runner_scores_alike_whatever_the_chunk_and_the_belief_type():
    # The chunk size is a cache decision (CHUNK_BYTES); it must never change a score.
    ep = oneshot_episode("paper-10x10", n=37, seed=4)
    runs = [run_localizer(_Varied(), ep, progress=False, chunk=c) for c in (1, 5, 16, 36, 37, 500, None)]
    runs.append(run_localizer(_Varied(lambda b: b.astype(np.float32)), ep, progress=False))
    runs.append(run_localizer(_Varied(lambda b: b.tolist()), ep, progress=False))
    for run in runs[1:]:
        for key in ("cell_error", "top1", "top5", "log_likelihood", "entropy"):
            np.testing.assert_array_equal(getattr(run, key), getattr(runs[0], key), err_msg=key)
    assert len(set(runs[0].cell_error.tolist())) > 3       # the beliefs did differ
    for bad in (0, -2, 2.5, True):
        with pytest.raises((ValueError, TypeError), match="chunk"):
            run_localizer(_Varied(), ep, progress=False, chunk=bad)


@pytest.mark.parametrize("keep", [[-1], [5], [2.9], ["x"]])
def test_runner_refuses_keep_indices_outside_the_episode(keep):
    # they were dropped (or 2.9 cut to 2) without a word, and the figure then lacked them
    ep = oneshot_episode("paper-10x10", n=5, seed=0)
    with pytest.raises((ValueError, TypeError), match="keep index"):
        run_localizer(localizers.make("uniform"), ep, keep=keep, progress=False)


def test_belief_panels_scale_a_tiny_belief_like_any_other(tmp_path):
    from PIL import Image

    from beliefloc_gym.evaluation.figures import belief_panels

    ep = oneshot_episode("paper-10x10", n=1, seed=0)
    free = ep.map.free_mask.astype(float)
    pixels = []
    for scale in (1.0, 1e-320):
        run = run_localizer(_DuckTyped(lambda s, c=scale: free * c), ep, label="duck", keep=[0], progress=False)
        pixels.append(np.asarray(Image.open(belief_panels(ep, {"duck": run}, [0], tmp_path / f"{scale}.png"))))
    np.testing.assert_array_equal(pixels[0], pixels[1])      # 1e-320 was drawn nearly black
    with pytest.raises(ValueError, match="1 titles for 2 pose indices"):      # an IndexError midway
        belief_panels(ep, {"duck": run}, [0, 0], tmp_path / "t.png", titles=["only one"])


@pytest.mark.parametrize("kidnap_at", [0, -3, 10, 15, 2.5])
def test_kidnap_at_outside_the_episode_is_refused(kidnap_at):
    from beliefloc_gym.evaluation import trajectory_episode
    from beliefloc_gym.evaluation.studies import tracking_phases

    # a float is the wrong type (TypeError), an int outside [1, n - 1] the wrong value
    err, match = (TypeError, "") if isinstance(kidnap_at, float) else (ValueError, r" in \[1, 9\]")
    with pytest.raises(err, match=r"kidnap_at \(or None\) must be an integer" + match):
        trajectory_episode("paper-10x10", n=10, kidnap_at=kidnap_at)
    with pytest.raises(err, match="kidnap_at"):
        tracking_phases(10, kidnap_at)


def test_point_cloud_round_trip_and_binning(tmp_path):
    m = builtin_map("paper-10x10")
    ep = oneshot_episode(n=12, seed=4)
    caster = GridRaycaster(m)
    spec = LidarSpec()
    clouds = []
    for x, y, th in ep.poses:  # returns as a foreign simulator would give them
        r = caster.cast(x, y, th + spec.bin_centers(), spec.max_range)
        ok = np.isfinite(r)
        a = spec.bin_centers()[ok]
        clouds.append(np.column_stack([r[ok] * np.cos(a), r[ok] * np.sin(a)]))
    path = save_point_clouds(tmp_path / "pc.npz", clouds, ep.poses)
    back, poses, odom = load_point_clouds(path)
    assert len(back) == len(clouds) and odom is None
    loaded = load_episode(path, m, spec)
    np.testing.assert_allclose(loaded.scans, ep.scans, atol=1e-4)
    np.testing.assert_array_equal(loaded.cells, ep.cells)
    # a file saved under another name is the same point clouds (it was refused as "not a shard")
    other = save_point_clouds(tmp_path / "clouds.pc", clouds, ep.poses)
    assert other == tmp_path / "clouds.pc"
    np.testing.assert_array_equal(load_episode(other, m, spec).scans, loaded.scans)


def test_airsim_conversion_flips_y_and_converts_ned(tmp_path):
    cloud = np.array([[3.0, 1.0]])  # forward 3, right 1
    path = convert_airsim([cloud, np.zeros((0, 2))], np.array([[10.0, 20.0, 0.0], [5.0, 5.0, np.pi / 2]]),
                          tmp_path / "air.npz")
    clouds, poses, _ = load_point_clouds(path)
    np.testing.assert_allclose(clouds[0], [[3.0, -1.0]])
    assert clouds[1].shape == (0, 2)
    np.testing.assert_allclose(poses[0], [20.0, 10.0, np.pi / 2])  # north-facing -> +y
    np.testing.assert_allclose(poses[1], [5.0, 5.0, 0.0], atol=1e-12)  # east-facing -> +x
    assert np.all(scan_from_points(clouds[1]) == -1)


def test_bad_external_files(tmp_path):
    m = builtin_map("paper-10x10")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError):
        load_episode(tmp_path / "junk.npz", m)
    np.savez(tmp_path / "wrong.npz", points=np.zeros((3, 2)), counts=np.array([1, 1]), poses=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="sum to 3"):
        load_point_clouds(tmp_path / "wrong.npz")
    with pytest.raises(ValueError, match="does not exist"):
        load_episode(tmp_path / "missing.npz", m)
    # poses from a bigger map: a map/dataset mismatch
    far = save_point_clouds(tmp_path / "far.npz", [np.zeros((0, 2))] * 2, np.array([[500.0, 5, 0], [15, 15, 0]]))
    with pytest.raises(ValueError, match="outside map"):
        load_episode(far, m)
    walls = save_point_clouds(tmp_path / "walls.npz", [np.zeros((0, 2))] * 2, np.array([[5.0, 5, 0], [5, 15, 0]]))
    with pytest.raises(ValueError, match="inside walls"):
        load_episode(walls, m)


def _write_plugin(tmp_path, monkeypatch):
    (tmp_path / "eval_test_plugin.py").write_text(textwrap.dedent("""
        import numpy as np
        import localizers

        class Corners(localizers.Localizer):
            name = "corners"
            def _reset(self, occupancy_map, spec):
                return occupancy_map.free_mask.astype(float)
            def _update(self, scan, odometry):
                # more mass where many bins see something: a crude but real localizer
                return self.map.free_mask * (1.0 + (scan > 0).mean())
    """))
    monkeypatch.syspath_prepend(str(tmp_path))


def test_cli_evaluates_a_user_plugin_and_is_reproducible(tmp_path, monkeypatch, capsys):
    _write_plugin(tmp_path, monkeypatch)
    args = ["evaluate", "-l", "uniform", "-l", "eval_test_plugin:Corners", "--n", "20", "--quiet",
            "--figures", "2"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "results.json").read_text())
    b = json.loads((tmp_path / "b" / "results.json").read_text())
    assert set(a["results"]) == {"uniform", "eval_test_plugin:Corners"}
    for k in a["results"]:
        assert a["results"][k]["per_step"]["cell_error"] == b["results"][k]["per_step"]["cell_error"]
    assert (tmp_path / "a" / "beliefs.png").stat().st_size > 0
    assert "eval_test_plugin:Corners" in (tmp_path / "a" / "results.md").read_text()
    assert "mean cell error" in capsys.readouterr().out
    sys.modules.pop("eval_test_plugin", None)


def test_cli_finds_a_plugin_in_the_current_folder(tmp_path, monkeypatch):
    """`beliefloc` is a console script: unlike `python -m`, it must add the current folder
    itself for `-l my_pkg.module:Class` next to the user's data."""
    (tmp_path / "my_pkg").mkdir()
    (tmp_path / "my_pkg" / "__init__.py").write_text("")
    (tmp_path / "my_pkg" / "cwd_plugin.py").write_text(textwrap.dedent("""
        import localizers

        class Flat(localizers.Localizer):
            def _reset(self, occupancy_map, spec):
                return occupancy_map.free_mask.astype(float)
            def _update(self, scan, odometry):
                return self.map.free_mask.astype(float)
    """))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert main(["evaluate", "-l", "my_pkg.cwd_plugin:Flat", "--n", "3", "--quiet", "--figures", "0",
                 "--out", str(tmp_path / "o")]) == 0
    assert sys.path[-1] == str(tmp_path)                    # appended: never shadows a package
    for mod in ("my_pkg.cwd_plugin", "my_pkg"):
        sys.modules.pop(mod, None)


def test_cli_resume_keeps_finished_localizers(tmp_path, capsys):
    out = str(tmp_path / "r")
    assert main(["evaluate", "-l", "uniform", "--n", "15", "--quiet", "--out", out, "--figures", "0"]) == 0
    assert main(["evaluate", "-l", "uniform", "-l", "uniform[]", "--n", "15", "--quiet", "--out", out,
                 "--resume", "--figures", "0"]) == 0
    assert "kept from the previous run" in capsys.readouterr().out
    res = json.loads((tmp_path / "r" / "results.json").read_text())["results"]
    assert set(res) == {"uniform", "uniform[]"}
    # another map with --resume must not mix results
    assert main(["evaluate", "-l", "uniform", "--n", "15", "--quiet", "--out", out, "--resume",
                 "--map", "paper-50x50"]) == 2


def test_cli_trajectory_and_bad_input(tmp_path, capsys):
    out = str(tmp_path / "t")
    assert main(["evaluate", "-l", "uniform", "--protocol", "trajectory", "--tracking", "--n", "12",
                 "--quiet", "--out", out]) == 0
    assert (tmp_path / "t" / "error_over_time.png").exists()
    assert main(["evaluate", "-l", "no-such-localizer", "--out", out]) == 2
    assert "unknown localizer" in capsys.readouterr().err
    assert main(["evaluate", "-l", "uniform", "--protocol", "dataset", "--out", out]) == 2
    (tmp_path / "bad.npz").write_bytes(b"garbage")
    assert main(["evaluate", "-l", "uniform", "--protocol", "dataset", "--dataset",
                 str(tmp_path / "bad.npz"), "--out", out]) == 2


def test_real_map_evaluation_resampled(tmp_path):
    assert main(["evaluate", "-l", "uniform", "--map", "lse-arena", "--cell-size", "0.25", "--max-range",
                 "4", "--n", "10", "--quiet", "--out", str(tmp_path / "lse")]) == 0
    meta = json.loads((tmp_path / "lse" / "results.json").read_text())["meta"]
    assert meta["cell_size"] == 0.25 and meta["map_shape"] == [12, 16]


def test_cli_evaluate_does_not_replace_an_earlier_run_without_a_word(tmp_path, capsys):
    # train and collect refused an existing --out; evaluate replaced its results silently
    out = str(tmp_path / "e")
    args = ["evaluate", "-l", "uniform", "--n", "6", "--quiet", "--figures", "0", "--out", out]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2
    assert "holds the results of an earlier run; pass --resume" in capsys.readouterr().err
    assert main(args + ["--overwrite"]) == 0
    traj = ["evaluate", "-l", "uniform", "--n", "6", "--quiet", "--out", out, "--protocol", "trajectory",
            "--overwrite"]
    assert main(traj) == 0 and (tmp_path / "e" / "error_over_time.png").exists()
    assert main(args + ["--overwrite"]) == 0       # one-shot, no figures: the trajectory's must go
    assert not (tmp_path / "e" / "error_over_time.png").exists()
    assert not (tmp_path / "e" / "beliefs.png").exists()
    assert main(args + ["--resume", "--overwrite"]) == 2
    assert "give one" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0



def test_run_all_refuses_two_localizers_of_one_label():
    # both were run and the second's result replaced the first's: two localizers, one row
    from beliefloc_gym.evaluation import run_all

    ep = oneshot_episode("paper-10x10", n=3, seed=0)
    for locs in (["uniform", "uniform"], [localizers.make("uniform"), localizers.make("uniform")]):
        with pytest.raises(ValueError, match="more than one localizer labelled 'uniform'.*mapping"):
            run_all(locs, ep, progress=False)
    assert list(run_all({"a": localizers.make("uniform"), "b": localizers.make("uniform")}, ep,
                        progress=False)) == ["a", "b"]


def test_studies_and_evaluate_refuse_two_localizers_of_one_label(tmp_path, capsys):
    # oneshot_study built a dict of the specs (one entry left), and `evaluate -l uniform -l
    # uniform` scored one and reported the other as kept from a previous run
    from beliefloc_gym.evaluation.studies import oneshot_study

    ep = oneshot_episode("paper-10x10", n=3, seed=0)
    with pytest.raises(ValueError, match="more than one localizer labelled 'uniform'"):
        oneshot_study(["uniform", "markov[mode=paper]", "uniform"], episode=ep, progress=False)
    out = tmp_path / "ev"
    assert main(["evaluate", "-l", "uniform", "-l", "uniform", "--n", "3", "--quiet", "--figures", "0",
                 "--out", str(out)]) == 2
    assert "more than one localizer labelled 'uniform'" in capsys.readouterr().err
    assert not out.exists()
    # one spec string is one localizer (it was iterated: "unknown localizer 'u'")
    assert list(oneshot_study("uniform", episode=ep, progress=False)[1]) == ["uniform"]


def test_markdown_table_keeps_a_label_with_backticks_in_its_code_span():
    # "`a`b`" closed the code span after "a" (CommonMark: the span ends at the next run of as
    # many backticks as opened it); a longer fence keeps the whole label in it
    from beliefloc_gym.evaluation import markdown_table

    rows = markdown_table({"uniform": {"top1": 0.5}, "a`b": {"top1": 0.5}, "``x": {"top1": 0.5},
                           "p|q": {"top1": 0.5}}).splitlines()[2:]
    assert [r.split(" | ")[0] for r in rows] == ["| `uniform`", "| ``a`b``", "| ``` ``x ```", "| `p\\|q`"]


def test_metric_vs_parameter_draws_a_parameter_of_zero(tmp_path, monkeypatch):
    # the axis was always logarithmic: p_rand = 0 fell off it and the figure drew the other
    # points on top of each other at its right edge
    from beliefloc_gym.evaluation import figures

    drawn = []
    monkeypatch.setattr(figures, "save_figure", lambda fig, path: drawn.append(fig) or path)
    for values in ([0.0, 0.05, 0.1], [8, 16, 36, 72]):
        figures.metric_vs_parameter(values, {"top1": [0.1, 0.2, 0.3, 0.4][:len(values)]}, tmp_path / "f.png", "x")
        ax = drawn[-1].axes[0]
        x = ax.transData.transform(np.column_stack([values, np.zeros(len(values))]))[:, 0]
        x0, x1 = ax.transAxes.transform([(0, 0), (1, 0)])[:, 0]
        assert np.all(np.isfinite(x)) and np.all(np.diff(x) > 1) and x0 - 1 <= x[0] and x[-1] <= x1 + 1, values
    assert ax.get_xscale() == "log"                       # positive values keep the log axis
    figures.pyplot().close("all")


@pytest.mark.parametrize("n, err", [(True, TypeError), (2.5, TypeError), ("5", TypeError), (0, ValueError)])
def test_episode_length_must_be_an_integer_of_at_least_one(n, err):
    # True made a 1-scan episode whose meta said n: true; 2.5 and "5" failed deep in gymnasium
    # or on a comparison, naming neither n nor what it must be
    for make in (oneshot_episode, trajectory_episode):
        with pytest.raises(err, match=r"^n must be an integer"):
            make("paper-10x10", n=n, seed=0)


def test_an_episode_without_scans_is_refused():
    # it scored to a summary of NaN means and infinite updates/s, written to results.json as
    # NaN and Infinity (not JSON) and to the table as "nan" and "inf", with numpy warnings
    from beliefloc_gym.evaluation import Episode

    m = builtin_map("paper-10x10")
    with pytest.raises(ValueError, match="at least one scan"):
        Episode(m, LidarSpec(), np.zeros((0, 720), np.float32), np.zeros((0, 3)), np.zeros((0, 2), np.int64),
                np.zeros((0, 3)), "oneshot")


def test_markdown_table_formats_numpy_numbers_like_python_ones():
    # a float32 mean (0.21666665) and an int64 count (123456) were written unformatted
    from beliefloc_gym.evaluation import markdown_table

    rows = [{"top1": np.float32([0.1, 0.2, 0.35]).mean(), "updates_per_second": np.int64(123456)},
            {"top1": 0.21666665, "updates_per_second": 123456}]
    a, b = (markdown_table({"x": r}).splitlines()[2] for r in rows)
    assert a == b == "| `x` | 0.217 | 123,456 |"
