"""The issue-3 measurement helpers (localizers.markov.evaluate), on tiny inputs."""

import numpy as np
import pytest

import localizers
from localizers.markov import MarkovLocalizer
from beliefloc_gym import LidarSpec
from beliefloc_gym.evaluation import trajectory_episode
from localizers.markov.evaluate import (argmax_distance, localization_steps, oneshot_study, plot_tracking,
                                        return_ceiling, tracking_study)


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
    bound = return_ceiling("paper-10x10", episodes=2, steps=8, kidnap_at=4)
    plot_tracking([res], str(tmp_path / "b.png"), bound=bound)
    assert (tmp_path / "b.png").stat().st_size > 1000


def test_return_ceiling_is_the_first_scan_with_a_return():
    # A 10 m box with a 12 m LiDAR sees a wall on every scan.
    first = return_ceiling("paper-10x10", episodes=3, steps=6, kidnap_at=3, lidar=LidarSpec(max_range=200.0))
    assert set(first) == {"start", "kidnap"}
    assert np.all(first["start"] == 1) and np.all(first["kidnap"] == 1)
    # With a 1 mm LiDAR nothing is ever seen: no localizer could be localized.
    none = return_ceiling("paper-10x10", episodes=2, steps=4, kidnap_at=None, lidar=LidarSpec(max_range=0.001))
    assert set(none) == {"start"} and np.all(np.isinf(none["start"]))
    # By hand on the same episodes as tracking_study.
    first = return_ceiling("paper-50x50", episodes=2, steps=12, kidnap_at=None)
    for e in range(2):
        ep = trajectory_episode("paper-50x50", n=12, seed=10_000 + e)
        hit = np.flatnonzero(np.any(ep.scans >= 0, axis=1))
        assert first["start"][e] == (hit[0] + 1 if hit.size else np.inf)
