"""The studies of beliefloc_gym.evaluation.studies (one-shot, tracking, bounds), on tiny inputs."""

import numpy as np
import pytest

import localizers
from localizers.markov import MarkovLocalizer
from beliefloc_gym import LidarSpec
from beliefloc_gym.evaluation import trajectory_episode
from beliefloc_gym.evaluation.studies import (TIE_KEEPER, RETURN_SEEN, TrackingResult, argmax_distance, first_returns,
                                        localization_steps, oneshot_study, plot_tracking, tracking_phases,
                                        tracking_study)


def test_localization_steps_definitions():
    inf = np.inf
    far = np.array([3, 2, 0, 1, 0, 0, 1, 0])
    assert localization_steps(far, 0, 8) == (3.0, 8.0)       # converged at scan 3; strict only at the last
    assert localization_steps(np.array([0, 0, 0]), 0, 3) == (1.0, 1.0)
    assert localization_steps(np.array([0, 2, 1, 1]), 0, 4) == (inf, inf)
    assert localization_steps(np.array([5, 5, 0, 0, 9, 0]), 2, 6) == (4.0, 4.0)   # phase-relative


def test_argmax_distance_counts_twins_as_not_localized():
    b = np.zeros((5, 5))
    b[1, 1] = 0.5
    assert argmax_distance(b, (1, 1)) == 0
    b[4, 3] = 0.5                                             # an exact twin elsewhere
    assert argmax_distance(b, (1, 1)) == 3


@pytest.mark.parametrize("answer, match", [(lambda shape: np.full(shape, np.nan), "NaN"),
                                           (lambda shape: np.ones(3), "shape")])
def test_tracking_study_refuses_bad_beliefs(answer, match):
    class Plugin:                        # duck-typed: no Localizer base class checks its output
        name = "plugin"

        def reset(self, occupancy_map, lidar_spec):
            self.shape = occupancy_map.shape

        def update(self, scan, odometry=None):
            return answer(self.shape)

    with pytest.raises(ValueError, match=f"(?s)plugin.*step 0.*{match}"):
        tracking_study(Plugin, episodes=1, steps=3, kidnap_at=None, label="plugin", progress=False, bounds=False)


def test_oneshot_study_runs_labels_and_specs():
    ep, rows = oneshot_study({"uniform": localizers.make("uniform"),
                              "paper": MarkovLocalizer("paper")}, n=6, seed=1, progress=False)
    assert len(ep) == 6 and set(rows) == {"uniform", "paper"}
    assert rows["uniform"]["mean_log_likelihood"] == pytest.approx(np.log(1 / 83))
    _, rows2 = oneshot_study(["markov[mode=paper]"], episode=ep, progress=False)
    assert rows2["markov[mode=paper]"]["mean_cell_error"] == pytest.approx(rows["paper"]["mean_cell_error"])


def test_tracking_study_and_plot(tmp_path):
    res = tracking_study(lambda: MarkovLocalizer("beam", headings=8, subcell=1), episodes=2, steps=8,
                         kidnap_at=4, label="tiny", progress=False)
    assert res.far.shape == (2, 8) and set(res.phases) == {"start", "kidnap"}
    s = res.summary()
    assert 0.0 <= s["start_converged_within_5"] <= 1.0 and s["episodes"] == 2
    assert res.curve("kidnap").shape == (4,)
    path = plot_tracking([res], str(tmp_path / "t.png"), title="tiny")
    assert (tmp_path / "t.png").stat().st_size > 1000 and path.endswith("t.png")
    assert set(res.first_return) == {"start", "kidnap"} and res.first_return["start"].shape == (2,)
    again = TrackingResult.from_far("tiny", res.far, res.phases, res.ms_per_step)
    for ph in res.phases:
        np.testing.assert_array_equal(again.steps[ph]["converged"], res.steps[ph]["converged"])
    assert again.bound("start") is None and again.references("start") == {}


def test_tracking_study_records_twin_bounds():
    res = tracking_study(lambda: localizers.make("uniform"), "paper-50x50", episodes=2, steps=8, kidnap_at=4,
                         progress=False)
    for kind in ("twins", "twins_walk"):
        for ph, (a, b) in res.phases.items():
            r = res.twins[kind][ph]
            assert r.shape == (2, b - a) and np.all((r > 0) & (r <= 1))
    # Knowing the steering rule can only split twins further.
    assert np.all(res.twins["twins_walk"]["start"] >= res.twins["twins"]["start"])
    mean = res.twins["twins"]["start"].mean(axis=0)
    bound = res.bound("start", "twins")
    np.testing.assert_allclose(bound, [mean[n:].min() for n in range(mean.size)])   # least over later scans
    tk = res.twins["tie_keeper"]["start"]
    assert tk.shape == (2, 4) and np.all(tk >= 0)
    refs = res.references("start")
    tie = refs[TIE_KEEPER]
    assert np.all(tie <= bound + 1e-12) and TIE_KEEPER not in res.references("kidnap")
    f = res.first_return["start"]
    np.testing.assert_allclose(refs[RETURN_SEEN], [np.mean(f <= n) for n in range(1, 5)])
    assert res.summary()["start_bound_twins_within_5"] == pytest.approx(bound[3])   # the phase has 4 scans
    with pytest.raises(ValueError, match="kind"):
        res.bound("start", "nope")
    quick = tracking_study(lambda: localizers.make("uniform"), "paper-50x50", episodes=1, steps=3, kidnap_at=None,
                           progress=False, bounds=False)
    assert quick.twins is None and quick.bound("start") is None


def test_first_returns_is_the_first_scan_with_a_return():
    phases = tracking_phases(6, 3)
    assert phases == {"start": (0, 3), "kidnap": (3, 6)} and tracking_phases(4, None) == {"start": (0, 4)}
    scans = -np.ones((6, 8))
    scans[1, 2] = 1.0                                          # start phase: first return at scan 2
    assert first_returns(scans, phases) == {"start": 2.0, "kidnap": np.inf}
    scans[5, 0] = 0.5
    assert first_returns(scans, phases)["kidnap"] == 3.0


def test_tracking_bound_matches_the_episodes():
    # A 200 m LiDAR in a 120 m box sees a wall on every scan; a 1 mm one never sees anything.
    far = tracking_study(lambda: MarkovLocalizer("paper"), episodes=2, steps=4, kidnap_at=2,
                         lidar=LidarSpec(max_range=200.0), progress=False)
    assert all(np.all(v == 1) for v in far.first_return.values())
    blind = tracking_study(lambda: localizers.make("uniform"), episodes=2, steps=4, kidnap_at=None,
                           lidar=LidarSpec(max_range=0.001), progress=False)
    assert np.all(np.isinf(blind.first_return["start"]))
    # By hand, on the same episodes as tracking_study.
    res = tracking_study(lambda: localizers.make("uniform"), "paper-50x50", episodes=2, steps=12,
                         kidnap_at=None, progress=False)
    for e in range(2):
        ep = trajectory_episode("paper-50x50", n=12, seed=10_000 + e)
        hit = np.flatnonzero(np.any(ep.scans >= 0, axis=1))
        assert res.first_return["start"][e] == (hit[0] + 1 if hit.size else np.inf)


def _synthetic(far, tie_far):
    """A TrackingResult over a 4-scan start phase whose tie-keeping localizer has the argmax
    distances ``tie_far`` (E, 4)."""
    phases = tracking_phases(4, None)
    ratios = np.full(np.shape(tie_far), 0.5)
    return TrackingResult.from_far("syn", np.asarray(far), phases, 1.0,
                                   twins={"twins": {"start": ratios}, "twins_walk": {"start": ratios},
                                          "tie_keeper": {"start": np.asarray(tie_far)}})


def test_tie_keeper_distance_counts_twins_per_cell_and_ties_at_the_farthest():
    from beliefloc_gym.evaluation.twins import tie_keeper_distance

    assert tie_keeper_distance(np.array([[3, 3]]), (3, 3)) == 0                 # no twin
    assert tie_keeper_distance(np.array([[3, 3], [3, 4]]), (3, 3)) == 1         # a tie one cell away
    assert tie_keeper_distance(np.array([[3, 3], [3, 3], [9, 9]]), (3, 3)) == 0   # two twins in the true cell win
    assert tie_keeper_distance(np.array([[3, 3], [9, 9], [9, 9]]), (3, 3)) == 6
    assert tie_keeper_distance(np.array([[3, 3], [5, 3], [1, 3]]), (3, 3)) == 2   # a three-way tie


def test_tie_keeper_line_is_per_episode_and_the_lag_compares_episode_by_episode():
    tie = [[2, 0, 0, 0],       # tie-keeper localized at scan 2
           [0, 0, 2, 0],       # exact at 1 and 2, 2 cells off at 3: localized from 4
           [0, 2, 2, 2],       # never
           [2, 2, 2, 0]]       # at the last scan
    far = [[5, 0, 0, 0],       # filter localized at 2: lag 0
           [4, 4, 4, 0],       # at 4: lag 0
           [0, 0, 0, 0],       # at 1 although the twins split: it broke a tie
           [3, 3, 3, 3]]       # never: the tie-keeper is, the filter never
    res = _synthetic(far, tie)
    np.testing.assert_array_equal(res.tie_keeper_steps("start"), [2, 4, np.inf, 4])
    assert res.tie_keeper_steps("kidnap") is None
    np.testing.assert_allclose(res.references("start")[TIE_KEEPER], [0, 0.25, 0.25, 0.75])
    # The per-scan share of exact answers would overstate it (0.5 at scans 1 and 2).
    assert res.references("start")[TIE_KEEPER][0] < np.mean(np.asarray(tie)[:, 0] == 0)
    lag = res.lag_behind_tie_keeper(n=2)
    assert lag["tie_within"] == 0.25 and lag["own_within"] == 0.5 and lag["both_within"] == 0.25
    assert lag["own_only_within"] == 0.25
    assert lag["both_in_phase"] == 2 and lag["lag_median"] == 0.0
    assert lag["tie_never_localized"] == 1 and lag["tie_in_phase"] == 3
    assert lag["missed_near"] == 0 and lag["missed_far"] == 0
    # Tie-keeper localized at scan 1 in both; the filter, only at 3 in both: first it
    # holds the neighbouring cell (near), then its argmax jumps 3 cells away (far).
    missed = _synthetic([[1, 1, 0, 0], [0, 3, 0, 0]], np.zeros((2, 4))).lag_behind_tie_keeper(n=2)
    assert missed["tie_within"] == 1.0 and missed["own_within"] == 0.0
    assert missed["missed_near"] == 1 and missed["missed_far"] == 1
    late = _synthetic([[5, 5, 5, 0]], np.zeros((1, 4))).lag_behind_tie_keeper()
    assert late["lag_median"] == 3.0 and late["lag_p90"] == 3.0
    assert TrackingResult.from_far("x", np.zeros((1, 4), int), tracking_phases(4, None), 1.0) \
        .lag_behind_tie_keeper() is None


def test_tracking_result_refuses_rows_of_other_episodes():
    with pytest.raises(ValueError, match="3 episodes, far holds 2"):
        TrackingResult.from_far("x", np.zeros((2, 4), int), tracking_phases(4, None), 1.0,
                                twins={"twins": {"start": np.ones((3, 4))}})
    with pytest.raises(ValueError, match="first_return"):
        TrackingResult.from_far("x", np.zeros((2, 4), int), tracking_phases(4, None), 1.0,
                                first_return={"start": np.ones(1)})


def test_tracking_study_times_steady_state_updates():
    # The first updates of a process (numba compiling or loading the filter's kernels: 0.3 s
    # and 0.7 s for the beam filter, whose steps take 14 ms) were timed as steps: a 20-episode
    # study's ms_per_step came out 4 % high, a 2-episode one several times the real cost.
    import time

    calls = []

    class SlowFirst:
        name = "slow-first"

        def reset(self, occupancy_map, lidar_spec):
            self.shape = occupancy_map.shape

        def update(self, scan, odometry=None):
            calls.append(odometry)
            if len(calls) <= 2:
                time.sleep(0.25)          # compiled on the first calls of the process
            return np.ones(self.shape)

    res = tracking_study(SlowFirst, episodes=2, steps=3, kidnap_at=None, label="s", progress=False, bounds=False)
    assert res.ms_per_step < 50.0         # 0.5 s over 6 timed steps was >= 83 ms a step
    assert len(calls) == 2 + 2 * 3 and res.far.shape == (2, 3)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(episodes=0), ValueError, "episodes must be an integer >= 1, got 0"),     # was ZeroDivisionError
    (dict(episodes=True), TypeError, "episodes must be an integer"),
    (dict(steps=0, kidnap_at=None), ValueError, "steps must be an integer >= 1, got 0"),
    (dict(steps=0), ValueError, "steps must be"),                       # was "kidnap_at ... in [1, -1]"
])
def test_tracking_study_checks_episodes_and_steps(kwargs, error, match):
    with pytest.raises(error, match=match):
        tracking_study(lambda: localizers.make("uniform"), **{"episodes": 1, "steps": 3, **kwargs},
                       progress=False, bounds=False)


@pytest.mark.parametrize("phases", [{"start": (0, 6)},                     # past far's 4 scans
                                    {"start": (0, 4), "kidnap": (4, 4)},   # empty
                                    {"start": (3, 1)}])
def test_tracking_result_refuses_phases_outside_far(phases):
    # They were taken: a (0, 6) phase over 4 scans had a 6-scan curve, all 1.0.
    with pytest.raises(ValueError, match="0 <= start < stop <= 4"):
        TrackingResult.from_far("x", np.zeros((2, 4), int), phases, 1.0)
    with pytest.raises(ValueError, match="shape"):
        TrackingResult.from_far("x", np.zeros(4, int), {"start": (0, 4)}, 1.0)
    with pytest.raises(ValueError, match=r"twins\['twins'\]\['start'\] must have shape \(2, scans of the phase 4\)"):
        TrackingResult.from_far("x", np.zeros((2, 4), int), {"start": (0, 4)}, 1.0,
                                twins={"twins": {"start": np.ones((2, 3))}})     # a 3-scan bound


def test_lag_behind_tie_keeper_stays_in_the_start_phase():
    # One cell off all start phase (never localized), far off after the kidnapping: with n
    # past the phase's 4 scans, the kidnap phase's scans made it "missed_far".
    far = np.array([[1, 1, 1, 1, 5, 5, 5, 5]])
    res = TrackingResult.from_far("x", far, tracking_phases(8, 4), 1.0, twins={"tie_keeper": {"start": np.zeros((1, 4))}})
    lag = res.lag_behind_tie_keeper(n=6)
    assert lag["tie_within"] == 1.0 and lag["own_within"] == 0.0
    assert lag["missed_near"] == 1 and lag["missed_far"] == 0


def _with_bounds(episodes, share):
    """A 4-scan start phase over ``episodes`` episodes whose twin shares are ``share`` (E,)."""
    ratios = np.repeat(np.asarray(share, dtype=float)[:, None], 4, axis=1)
    return TrackingResult.from_far(f"{episodes} episodes", np.zeros((episodes, 4), int), tracking_phases(4, None),
                                   1.0, twins={"twins": {"start": ratios}, "twins_walk": {"start": ratios},
                                               "tie_keeper": {"start": np.zeros((episodes, 4))}},
                                   first_return={"start": np.ones(episodes)})


def test_plot_tracking_draws_the_bounds_of_the_most_episodes(monkeypatch, tmp_path):
    # A run over the first episode only, listed first (eval_markov's paper rows run a quarter
    # of them), drew its one-episode bound (1.0) beside the 4-episode curves; the 4-episode
    # bound is 0.25.
    from beliefloc_gym.evaluation import figures
    from beliefloc_gym.evaluation.studies import BOUNDS

    drawn = {}
    real = figures.save_figure

    def keep(fig, path, dpi=130):
        drawn.update({line.get_label(): line.get_ydata() for line in fig.axes[0].lines})
        return real(fig, path, dpi)

    monkeypatch.setattr(figures, "save_figure", keep)
    small, big = _with_bounds(1, [1.0]), _with_bounds(4, [1.0, 0.0, 0.0, 0.0])
    plot_tracking([small, big], str(tmp_path / "t.png"))
    np.testing.assert_allclose(drawn[BOUNDS["twins"]], big.bound("start"))
    np.testing.assert_allclose(drawn[BOUNDS["twins"]], 0.25)
    np.testing.assert_allclose(drawn[RETURN_SEEN], 1.0)
    with pytest.raises(ValueError, match="at least one"):
        plot_tracking([], str(tmp_path / "none.png"))
