"""External episodes (point-cloud files): malformed files and poses in walls."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from beliefloc_gym import builtin_map
from beliefloc_gym.evaluation.external import (WALL_TOLERANCE, convert_airsim, load_episode, load_point_clouds,
                                               save_point_clouds)


@pytest.fixture(scope="module")
def p10():
    return builtin_map("paper-10x10")


def _free_poses(m, n, seed=0):
    """``n`` poses at the centres of random free cells of ``m``."""
    rows, cols = np.nonzero(m.grid == 0)
    pick = np.random.default_rng(seed).integers(0, rows.size, n)
    xy = m.origin + (np.column_stack([cols[pick], rows[pick]]) + 0.5) * m.cell_size
    return np.column_stack([xy, np.zeros(n)])


def _wall_pose(m):
    r, c = np.argwhere(m.grid == 1)[0]
    return np.array([m.origin[0] + (c + 0.5) * m.cell_size, m.origin[1] + (r + 0.5) * m.cell_size, 0.0])


def _empty(n):
    return [np.zeros((0, 2))] * n


def test_a_few_poses_in_walls_are_kept_with_a_warning_giving_their_count(tmp_path, p10):
    poses = _free_poses(p10, 40)
    poses[[3, 17]] = _wall_pose(p10)                 # 2 of 40 = 5 %: the most tolerated
    assert 2 <= WALL_TOLERANCE * 40
    path = save_point_clouds(tmp_path / "near.npz", _empty(40), poses)
    with pytest.warns(UserWarning, match=r"2 of 40 poses \(index 3, 17\) lie in occupied cells"):
        ep = load_episode(path, p10)
    assert len(ep) == 40 and p10.grid[tuple(ep.cells[3])] == 1


def test_poses_all_in_free_cells_give_no_warning(tmp_path, p10):
    path = save_point_clouds(tmp_path / "free.npz", _empty(10), _free_poses(p10, 10))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_episode(path, p10)


def test_more_poses_in_walls_than_tolerated_are_an_error(tmp_path, p10):
    poses = _free_poses(p10, 40)
    poses[[1, 2, 3]] = _wall_pose(p10)               # 3 of 40 = 7.5 %
    path = save_point_clouds(tmp_path / "walls.npz", _empty(40), poses)
    with pytest.raises(ValueError, match=r"walls\.npz: 3 of 40 poses \(8%\) are inside walls.*more than the 5%"):
        load_episode(path, p10)


def test_float_counts_are_a_clear_error(tmp_path, p10):
    np.savez(tmp_path / "fc.npz", points=np.zeros((2, 2)), counts=np.array([1.0, 1.0]),
             poses=_free_poses(p10, 2))
    with pytest.raises(ValueError, match=r"fc\.npz: counts must be integers.*got dtype float64"):
        load_point_clouds(tmp_path / "fc.npz")
    with pytest.raises(ValueError, match="counts must be integers"):
        load_episode(tmp_path / "fc.npz", p10)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_odometry_is_an_error(tmp_path, p10, bad):
    odom = np.zeros((3, 3))
    odom[1, 2] = bad
    poses = _free_poses(p10, 3)
    with pytest.raises(ValueError, match="odometry contain NaN or inf"):   # the writer refuses too
        save_point_clouds(tmp_path / "odo.npz", _empty(3), poses, odometry=odom)
    path = tmp_path / "odo.npz"
    np.savez(path, points=np.zeros((0, 2)), counts=np.zeros(3, np.int64), poses=poses, odometry=odom)
    with pytest.raises(ValueError, match=r"odo\.npz: odometry contain NaN or inf"):
        load_episode(path, p10)


def test_odometry_of_the_wrong_shape_or_type_is_an_error(tmp_path, p10):
    poses = _free_poses(p10, 3)
    with pytest.raises(ValueError, match=r"odometry must have shape \(3, 3\)"):   # the writer refuses too
        save_point_clouds(tmp_path / "short.npz", _empty(3), poses, odometry=np.zeros((2, 3)))
    path = tmp_path / "short.npz"
    np.savez(path, points=np.zeros((0, 2)), counts=np.zeros(3, np.int64), poses=poses, odometry=np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"odometry must have shape \(3, 3\), got \(2, 3\)"):
        load_episode(path, p10)
    np.savez(tmp_path / "text.npz", points=np.zeros((0, 2)), counts=np.zeros(3, np.int64), poses=poses,
             odometry=np.full((3, 3), "a"))
    with pytest.raises(ValueError, match=r"odometry must be real numbers.*got dtype <U1"):
        load_episode(tmp_path / "text.npz", p10)


def test_finite_odometry_is_loaded(tmp_path, p10):
    odom = np.arange(9.0).reshape(3, 3)
    path = save_point_clouds(tmp_path / "ok.npz", _empty(3), _free_poses(p10, 3), odometry=odom)
    np.testing.assert_array_equal(load_episode(path, p10).odometry, odom)


def test_an_episode_refuses_non_finite_odometry():
    import dataclasses

    from beliefloc_gym.evaluation import oneshot_episode

    ep = oneshot_episode("paper-10x10", n=3, seed=0)
    odo = ep.odometry.copy()
    odo[1, 2] = np.nan
    with pytest.raises(ValueError, match="episode odometry contain NaN or inf"):
        dataclasses.replace(ep, odometry=odo)


@pytest.mark.parametrize("cloud", [np.array([[1.0, 0.0, 9.0], [0.0, 2.0, 9.0]]),   # x, y, z
                                   np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]),   # (2, n): transposed
                                   np.array([1.0, 2.0, 3.0, 4.0])])                # flat
def test_clouds_of_another_shape_are_refused_not_reshaped(tmp_path, p10, cloud):
    # reshape(-1, 2) ran before the shape check: an x, y, z cloud was saved scrambled
    poses = _free_poses(p10, 1)
    with pytest.raises(ValueError, match=r"cloud 0 must have shape \(n, 2\)"):
        save_point_clouds(tmp_path / "c.npz", [cloud], poses)
    with pytest.raises(ValueError, match=r"cloud 0 must have shape \(n, 2\)"):
        convert_airsim([cloud], poses, tmp_path / "a.npz")
    assert not list(tmp_path.iterdir())


def test_counts_that_wrap_around_int64_are_refused(tmp_path, p10):
    np.savez(tmp_path / "w.npz", points=np.zeros((2, 2)), counts=np.array([2 ** 62] * 4 + [2], np.int64),
             poses=_free_poses(p10, 5))
    with pytest.raises(ValueError, match="counts must be"):
        load_point_clouds(tmp_path / "w.npz")
