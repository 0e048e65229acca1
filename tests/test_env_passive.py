"""`GridLidarLoc-v0`: API checkers, determinism, vector envs, reset/kidnap, reward, info,
bad actions and arguments, rendering, map and lidar options."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import beliefloc_gym
from beliefloc_gym import ENV_IDS, LidarSpec, OccupancyMap, builtin_map
from beliefloc_gym.envs import GridLidarLocEnv
from beliefloc_gym.envs.passive import GridLidarLocConfig

PASSIVE = "GridLidarLoc-v0"
PASSIVE_VARIANTS = [dict(raycaster=r, motion=m) for r in ("grid", "pymunk")
                    for m in ("teleport", "random_walk")]


def _variants(env_id: str) -> list[dict]:
    # The passive env takes raycaster/motion; other ids are checked with their defaults
    # (their own test files cover their specific arguments).
    return PASSIVE_VARIANTS if env_id == PASSIVE else [{}]


CHECK_CASES = [pytest.param(env_id, kw, id=f"{env_id}-{'-'.join(kw.values()) or 'default'}")
               for env_id in ENV_IDS for kw in _variants(env_id)]


def _uniform(shape) -> np.ndarray:
    return np.full(shape, 1.0 / (shape[0] * shape[1]), dtype=np.float32)


def _one_hot(shape, cell) -> np.ndarray:
    b = np.zeros(shape, dtype=np.float32)
    b[cell] = 1.0
    return b


# ---------------------------------------------------------------------- registration / checkers
def test_registered_ids():
    assert PASSIVE in ENV_IDS
    for env_id in ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id, kwargs", CHECK_CASES)
def test_gymnasium_check_env(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    # Gymnasium's checker reports API problems (spaces, dtypes, seeding) as warnings
    assert not [str(w.message) for w in caught], [str(w.message) for w in caught]
    env.close()


def test_check_env_where_the_walk_keeps_touching_walls():
    """A 0.6 m wide room: the robot is in contact nearly every step. Chipmunk's state of
    the last contact (bias velocity, cached impulses) survived reset, so a seeded reset did
    not replay and check_env failed ("Deterministic step observations are not equivalent")."""
    m = OccupancyMap(np.zeros((2, 7), np.uint8), cell_size=0.3)
    env = gym.make(PASSIVE, map=m, motion="random_walk")
    gym_check_env(env.unwrapped)
    runs = []
    for _ in range(2):
        env.reset(seed=123)
        runs.append([env.step(_uniform(m.shape))[4]["pose"] for _ in range(5)])
    assert runs[0] == runs[1]


@pytest.mark.parametrize("env_id, kwargs", CHECK_CASES)
def test_sb3_check_env(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    sb3_check_env(env, warn=False)
    env.close()


def test_gymnasium_check_env_with_rendering():
    env = gym.make(PASSIVE, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    assert not [str(w.message) for w in caught]
    env.close()


def test_defaults_match_design():
    env = gym.make(PASSIVE)
    base = env.unwrapped
    assert base.occupancy_map == builtin_map("paper-10x10")
    assert base.lidar == LidarSpec()  # 720 bins, 10 m, exact
    assert base.lidar.bins == 720 and base.lidar.max_range == 10.0
    assert env.spec.max_episode_steps == 100
    obs, info = env.reset(seed=0)
    assert set(obs) == {"scan", "map", "odometry"}
    assert obs["scan"].shape == (720,) and obs["scan"].dtype == np.float32
    assert obs["map"].shape == (12, 12) and obs["map"].dtype == np.uint8
    np.testing.assert_array_equal(obs["map"], base.occupancy_map.grid)
    assert obs["odometry"].shape == (3,) and obs["odometry"].dtype == np.float32
    assert (obs["odometry"] == 0).all()
    assert env.action_space.shape == (12, 12)
    assert env.observation_space.contains(obs)
    assert len(info["pose"]) == 3 and info["cell"] == base.occupancy_map.cell_of(*info["pose"][:2])
    env.close()


def test_truncation_after_max_episode_steps():
    env = gym.make(PASSIVE)
    env.reset(seed=0)
    u = _uniform((12, 12))
    for t in range(100):
        _, _, terminated, truncated, _ = env.step(u)
        assert not terminated
        assert truncated == (t == 99)
    env.close()


# ---------------------------------------------------------------------- determinism
def _rollout(seed: int, steps: int = 20, **kwargs):
    env = gym.make(PASSIVE, lidar=dict(noise_std=0.02, dropout=0.05, angle_jitter=0.002), **kwargs)
    shape = env.action_space.shape
    actions = np.random.default_rng(1000)  # same beliefs for every rollout
    obs, info = env.reset(seed=seed)
    scans, odoms, poses, rewards = [obs["scan"].copy()], [obs["odometry"].copy()], [info["pose"]], []
    for _ in range(steps):
        obs, r, _, _, info = env.step(actions.random(shape).astype(np.float32))
        scans.append(obs["scan"].copy())
        odoms.append(obs["odometry"].copy())
        poses.append(info["pose"])
        rewards.append(r)
    env.close()
    return np.array(scans), np.array(odoms), np.array(poses), np.array(rewards)


@pytest.mark.parametrize("kwargs", PASSIVE_VARIANTS, ids=lambda k: "-".join(k.values()))
def test_same_seed_same_trajectory(kwargs):
    a = _rollout(7, **kwargs)
    b = _rollout(7, **kwargs)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = _rollout(8, **kwargs)
    assert not np.array_equal(a[2], c[2]), "different seeds should give different poses"
    assert not np.array_equal(a[0], c[0])


def test_reseeding_an_env_replays_it():
    env = gym.make(PASSIVE, motion="random_walk")
    u = _uniform((12, 12))
    runs = []
    for _ in range(2):
        _, info = env.reset(seed=3)
        runs.append([info["pose"]] + [env.step(u)[4]["pose"] for _ in range(10)])
    assert runs[0] == runs[1]
    env.close()


def test_make_vec_async():
    envs = gym.make_vec(PASSIVE, num_envs=2, vectorization_mode="async")
    try:
        obs, info = envs.reset(seed=0)
        assert obs["scan"].shape == (2, 720) and obs["map"].shape == (2, 12, 12)
        assert not np.array_equal(info["pose"][0], info["pose"][1])
        beliefs = np.stack([_uniform((12, 12))] * 2)
        for _ in range(3):
            obs, rewards, terminated, truncated, info = envs.step(beliefs)
        assert rewards.shape == (2,) and np.all(np.isfinite(rewards))
        assert rewards == pytest.approx(np.log(1 / 144) * np.ones(2))  # uniform over all cells
        assert not terminated.any() and not truncated.any()
        assert obs["scan"].dtype == np.float32 and np.all((obs["scan"] == -1) | (obs["scan"] >= 0))
    finally:
        envs.close()
    # the subprocesses compute exactly what in-process envs compute
    sync = gym.make_vec(PASSIVE, num_envs=2, vectorization_mode="sync")
    s_obs, _ = sync.reset(seed=0)
    for _ in range(3):
        s_obs, *_ = sync.step(beliefs)
    sync.close()
    np.testing.assert_array_equal(s_obs["scan"], obs["scan"])


# ---------------------------------------------------------------------- reset / kidnap
class TestResetAndKidnap:
    def test_pose_option(self):
        env = gym.make(PASSIVE)
        m = env.unwrapped.occupancy_map
        pose = (34.5, 56.25, 0.75)
        obs, info = env.reset(seed=0, options={"pose": pose})
        assert info["pose"] == pytest.approx(pose, abs=1e-12)
        assert info["cell"] == m.cell_of(34.5, 56.25) == (5, 3)
        assert env.unwrapped.pose == pytest.approx(pose, abs=1e-12)
        # heading is wrapped into (-pi, pi]
        _, info = env.reset(options={"pose": (34.5, 56.25, 3 * math.pi)})
        assert info["pose"][2] == pytest.approx(math.pi)
        _, info = env.reset(options={"pose": np.array([34.5, 56.25, -math.pi])})
        assert info["pose"][2] == pytest.approx(math.pi)
        env.close()

    @pytest.mark.parametrize("pose, match", [
        ((5.0, 5.0, 0.0), "wall"),               # border wall cell (0, 0)
        ((11.0, 15.0, 0.0), "wall"),             # free cell but the 2 m robot touches the wall
        ((-30.0, 15.0, 0.0), "outside the map"),  # it said "into a wall"
        ((15.0, math.nan, 0.0), "finite"),
        ((15.0, 15.0), "pose"),
        ("here", "pose"),
    ])
    def test_bad_pose_option(self, pose, match):
        env = gym.make(PASSIVE)
        with pytest.raises(ValueError, match=match):
            env.reset(seed=0, options={"pose": pose})
        env.close()

    @pytest.mark.parametrize("pose", ["220", ("22", "22", "0"), {22.0, 23.0, 0.0},
                                      {15.0: 0.0, 16.0: 1.0, 0.5: 2.0}, [15.0, 15.0, "0"], b"220"])
    def test_garbage_pose_is_refused_not_parsed(self, pose):
        # "220" was the pose (2, 2, 0); a set or a dict's keys were taken as (x, y, theta)
        env = gym.make(PASSIVE)
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"pose must be \(x, y, theta\), three real numbers"):
            env.reset(options={"pose": pose})
        with pytest.raises(ValueError, match=r"pose must be \(x, y, theta\), three real numbers"):
            env.unwrapped.kidnap(pose)
        _, info = env.reset(options={"pose": np.array([15.0, 16.0, 0.5], np.float32)})
        assert info["pose"] == pytest.approx((15.0, 16.0, 0.5))
        env.close()

    def test_unknown_reset_option(self):
        env = gym.make(PASSIVE)
        with pytest.raises(ValueError, match="unknown reset option"):
            env.reset(options={"teleport": True})
        # not a mapping: read as its letters, it was "unknown reset option(s) ['e', 'o', 'p', 's']"
        for options in ("pose", [("pose", (15.0, 16.0, 0.5))]):
            with pytest.raises(TypeError, match="reset options must be a dict"):
                env.reset(options=options)
        env.close()

    @pytest.mark.parametrize("options", [{"pose": (5.0, 5.0, 0.0)}, {"teleport": True}], ids=["wall", "unknown"])
    def test_a_refused_reset_changes_nothing(self, options):
        # The seed was applied before the options were checked: after the ValueError the
        # episode went on (kidnapping pending and all) with the refused reset's random stream.
        runs = []
        for refused in (False, True):
            env = GridLidarLocEnv()
            env.reset(seed=0)
            env.step(_uniform((12, 12)))
            env.kidnap()
            if refused:
                with pytest.raises(ValueError):
                    env.reset(seed=1, options=options)
            runs.append([env.step(_uniform((12, 12)))[4]["pose"] for _ in range(3)])
        assert runs[0] == runs[1]

    def test_kidnap_teleports_with_zero_odometry(self):
        env = gym.make(PASSIVE, motion="random_walk")
        base = env.unwrapped
        u = _uniform((12, 12))
        env.reset(seed=1)
        obs, *_, info = env.step(u)
        assert np.abs(obs["odometry"]).sum() > 0 and info["kidnapped"] is False
        target = (95.0, 15.0, -2.0)  # cell (1, 9)
        base.kidnap(target)
        obs, *_, info = env.step(u)
        assert info["kidnapped"] is True
        assert info["pose"] == pytest.approx(target, abs=1e-12)
        assert (obs["odometry"] == 0).all()
        obs, *_, info = env.step(u)  # back to normal tracking
        assert info["kidnapped"] is False and np.abs(obs["odometry"]).sum() > 0
        # random kidnap: a new collision-free pose, odometry says nothing moved
        before = info["pose"]
        base.kidnap()
        obs, *_, info = env.step(u)
        assert info["kidnapped"] is True and (obs["odometry"] == 0).all()
        assert info["pose"] != before
        assert not base.world.collides(*info["pose"][:2])
        with pytest.raises(ValueError, match="wall"):
            base.kidnap((5.0, 5.0, 0.0))
        env.close()

    def test_every_pose_a_walk_produces_can_be_restored(self):
        """After a wall contact the physics leaves the robot overlapping the wall by up to
        its contact slop; reset(pose=...) and kidnap(pose) accept such poses."""
        env = gym.make("GridLidarLoc-v0", motion="random_walk")
        obs, info = env.reset(seed=0)
        base = env.unwrapped
        u = _uniform(obs["map"].shape)
        touching = 0
        for _ in range(300):
            obs, *_, info = env.step(u)
            x, y, th = info["pose"]
            assert base.world.placeable(x, y)
            if base.world.collides(x, y):
                touching += 1
                base.kidnap((x, y, th))
        assert touching > 0                                  # the case was exercised
        obs, info = env.reset(options={"pose": (x, y, th)})
        assert info["pose"] == pytest.approx((x, y, th), abs=1e-12)
        env.close()

    def test_teleport_mode_has_zero_odometry(self):
        env = gym.make(PASSIVE, motion="teleport")
        env.reset(seed=2)
        poses = []
        for _ in range(10):
            obs, *_, info = env.step(_uniform((12, 12)))
            assert (obs["odometry"] == 0).all()
            poses.append(info["pose"])
        assert len(set(poses)) == 10
        env.close()


# ---------------------------------------------------------------------- reward / info
class TestRewardAndInfo:
    def test_one_hot_on_true_cell_scores_zero(self):
        env = gym.make(PASSIVE)
        _, info = env.reset(seed=0)
        for _ in range(15):
            answered = info["cell"]
            obs, reward, _, _, info = env.step(_one_hot((12, 12), answered))
            assert reward == 0.0
            assert info["top1"] == 1.0 and info["cell_error"] == 0.0
            assert info["log_likelihood"] == 0.0
            # scored against the observation it answered, not the new one
            assert info["scored_cell"] == answered
        env.close()

    def test_scored_against_the_answered_observation(self):
        env = gym.make(PASSIVE)
        _, info = env.reset(seed=5)
        moved = 0
        for _ in range(10):
            previous = info["cell"]
            _, reward, _, _, info = env.step(_one_hot((12, 12), previous))
            assert reward == 0.0
            moved += info["cell"] != previous
        assert moved > 0  # the check above would fail if the new pose were used
        env.close()

    def test_one_hot_elsewhere_hits_the_floor(self):
        env = gym.make(PASSIVE)
        m = env.unwrapped.occupancy_map
        _, info = env.reset(seed=0, options={"pose": (15.0, 15.0, 0.0)})  # cell (1, 1)
        wrong = (9, 2)
        _, reward, _, _, info = env.step(_one_hot((12, 12), wrong))
        assert reward == pytest.approx(math.log(1e-6))
        assert info["top1"] == 0.0
        assert info["cell_error"] == pytest.approx(math.hypot(9 - 1, 2 - 1))
        assert info["log_likelihood"] == -math.inf
        assert m.grid[wrong] == 1  # mass on a wall is kept, and is simply wrong
        env.close()

    def test_partial_mass_and_normalization(self):
        env = gym.make(PASSIVE)
        env.reset(seed=0, options={"pose": (15.0, 15.0, 0.0)})
        b = np.zeros((12, 12), np.float32)
        b[1, 1], b[1, 3], b[3, 1], b[3, 3] = 1.0, 1.0, 1.0, 1.0  # unnormalized, 1/4 on truth
        _, reward, _, _, info = env.step(b * 7.0)
        assert reward == pytest.approx(math.log(0.25))
        assert info["top1"] == pytest.approx(0.25)  # four-way tie
        assert info["cell_error"] == pytest.approx(math.sqrt(2))  # mean at cell (2, 2)
        env.close()

    def test_uniform_over_free_cells(self):
        env = gym.make(PASSIVE)
        m = env.unwrapped.occupancy_map
        env.reset(seed=0)
        b = m.free_mask.astype(np.float32)
        _, reward, *_ = env.step(b)
        assert reward == pytest.approx(math.log(1 / 83))  # documented: about -4.42
        env.close()

    def test_custom_reward_floor(self):
        env = gym.make(PASSIVE, reward_floor=1e-3)
        env.reset(seed=0, options={"pose": (15.0, 15.0, 0.0)})
        _, reward, *_ = env.step(_one_hot((12, 12), (5, 5)))
        assert reward == pytest.approx(math.log(1e-3))
        env.close()
        for bad in (0.0, 1.0, -1e-3):
            with pytest.raises(ValueError, match="reward_floor"):
                GridLidarLocEnv(reward_floor=bad)

    def test_info_cell_error_matches_world_geometry(self, rng):
        """Eq. 5 computed from world coordinates: expected position -> its cell -> L2."""
        env = gym.make(PASSIVE)
        m = env.unwrapped.occupancy_map
        _, info = env.reset(seed=0)
        centers = m.cell_centers()
        for _ in range(10):
            b = rng.random((12, 12)) ** 4
            truth = info["cell"]
            _, _, _, _, info = env.step(b.astype(np.float32))
            bn = b.astype(np.float32).astype(np.float64)
            bn /= bn.sum()
            ex, ey = (centers * bn[..., None]).sum(axis=(0, 1))
            er, ec = m.cell_of(ex, ey)
            assert info["cell_error"] == pytest.approx(math.hypot(er - truth[0], ec - truth[1]))
            assert info["top1"] == float(np.argmax(bn) == truth[0] * 12 + truth[1])
        env.close()


# ---------------------------------------------------------------------- bad actions / args
class TestBadInput:
    @pytest.mark.parametrize("action, match", [
        (np.ones((12, 11)), "shape"),
        (np.ones(144), "shape"),
        (np.ones((1, 12, 12)), "shape"),
        (np.ones(()), "shape"),
        (-np.ones((12, 12)), "negative"),
        (np.where(np.eye(12) > 0, -0.5, 1.0), "negative"),
        (np.full((12, 12), np.nan), "NaN"),
        (np.where(np.eye(12) > 0, np.nan, 1.0), "NaN"),
        (np.where(np.eye(12) > 0, np.inf, 1.0), "NaN or inf"),
        (np.zeros((12, 12)), "no mass"),
    ])
    def test_bad_belief_raises_value_error(self, action, match):
        env = gym.make(PASSIVE)
        env.reset(seed=0)
        with pytest.raises(ValueError, match=match):
            env.step(action)
        env.close()

    @pytest.mark.parametrize("action", [
        "uniform", {"cell": 3}, object(),
        # numpy would drop the imaginary part / parse the text / count days
        np.full((12, 12), 1 + 1j), np.full((12, 12), "1"), np.ones((12, 12), "datetime64[D]"),
    ], ids=["str", "dict", "object", "complex", "text", "dates"])
    def test_non_numeric_belief(self, action):
        env = GridLidarLocEnv()
        env.reset(seed=0)
        with pytest.raises((TypeError, ValueError), match="belief"):
            env.step(action)

    @pytest.mark.parametrize("kwargs, exc, match", [
        (dict(speed=3), TypeError, "unknown GridLidarLoc argument"),
        (dict(motion="fly"), ValueError, "motion"),
        (dict(raycaster="laser"), ValueError, "raycaster"),
        (dict(pose_density="volume"), ValueError, "pose_density must be one of"),
        (dict(render_mode="ascii"), ValueError, "render_mode"),
        (dict(lidar=720), TypeError, "lidar"),
        (dict(lidar={"beams": 3}), ValueError, "unknown LidarSpec field"),
        (dict(lidar={"bins": 0}), ValueError, "bins"),
        (dict(map="no-such-map"), ValueError, "no-such-map"),
        (dict(map=12), TypeError, "map"),
        (dict(robot_radius=-1.0), ValueError, "robot_radius"),
        (dict(robot_radius=60.0), ValueError, "fits in no free cell"),
        (dict(robot_radius="a"), TypeError, "robot_radius must be a number of metres"),
        (dict(motion="random_walk", step_length=-1.0), ValueError, "step_length must be a finite number of metres > 0"),
        (dict(turn_std=-1.0), ValueError, "turn_std must be a finite number of radians >= 0"),
        (dict(turn_std="x"), TypeError, "turn_std"),
        (dict(odometry_noise=3), TypeError, "odometry_noise must be an OdometryNoise"),
        (dict(odometry_noise={"trans": 0.1}), TypeError, "odometry_noise: .*fields"),
        (dict(reward_floor="x"), TypeError, "reward_floor"),
        (dict(reward_floor=1.0), ValueError, r"reward_floor must be a finite number in \(0\.0, 1\.0\)"),
        (dict(map_cell_size="x"), TypeError, "map_cell_size"),
    ])
    def test_bad_config(self, kwargs, exc, match):
        with pytest.raises(exc, match=match):
            GridLidarLocEnv(**kwargs)

    def test_numpy_values_are_numbers(self):
        env = gym.make(PASSIVE, motion="random_walk", robot_radius=np.array(1.5), reward_floor=np.float32(1e-6),
                       turn_std=np.array(0.3), step_length=np.float64(4.0))
        env.reset(seed=0)
        assert env.unwrapped.world.robot_radius == 1.5
        env.close()

    def test_config_checks_lidar_and_noise_when_made(self):
        with pytest.raises(ValueError, match="bins"):
            GridLidarLocConfig(lidar={"bins": -1})
        with pytest.raises(ValueError, match="OdometryNoise.trans_per_m"):
            GridLidarLocConfig(odometry_noise={"trans_per_m": -1.0})

    def test_bad_config_through_gym_make(self):
        with pytest.raises(TypeError, match="unknown"):
            gym.make(PASSIVE, speed=3)
        # a huge robot took minutes (its collision check visits (radius / cell)^2 cells)
        with pytest.raises(ValueError, match="fits in no free cell .* wider than the map"):
            gym.make(PASSIVE, robot_radius=1e9)
        # a huge cell size allocated the padded source grid first (MemoryError)
        with pytest.raises(ValueError, match="leaves no free cell"):
            gym.make(PASSIVE, map_cell_size=1e9)
        with pytest.raises(ValueError, match="motion"):
            gym.make(PASSIVE, motion="fly")


    def test_a_belief_tensor_that_requires_grad_is_scored(self):
        torch = pytest.importorskip("torch")
        env = gym.make(PASSIVE)
        env.reset(seed=0)
        pose = (15.0, 16.0, 0.0)
        rewards = []
        for belief in (np.full((12, 12), 0.5), torch.full((12, 12), 0.5, requires_grad=True)):
            env.unwrapped.kidnap(pose)
            env.step(_uniform((12, 12)))
            _, reward, *_ = env.step(belief)       # was torch's "Can't call numpy() on Tensor ..."
            rewards.append(reward)
        assert rewards[0] == rewards[1] == pytest.approx(math.log(1 / 144))
        env.close()


# ---------------------------------------------------------------------- rendering
class TestRender:
    def test_rgb_array_frame_changes_with_the_belief(self):
        env = gym.make(PASSIVE, render_mode="rgb_array")
        base = env.unwrapped
        pose = (55.0, 45.0, 0.3)
        env.reset(seed=0, options={"pose": pose})
        frame0 = env.render()
        assert frame0.dtype == np.uint8 and frame0.ndim == 3 and frame0.shape[2] == 3
        h, w = base.occupancy_map.shape
        assert frame0.shape[0] % h == 0 and frame0.shape[1] % w == 0
        assert frame0.shape[0] // h == frame0.shape[1] // w >= 2

        def frame_after(belief):
            base.kidnap(pose)  # same pose and scan, only the belief differs
            env.step(belief)
            return env.render()

        assert base.occupancy_map.grid[2, 10] == 0 and base.occupancy_map.grid[9, 3] == 0
        fa = frame_after(_one_hot((12, 12), (2, 10)))
        fb = frame_after(_one_hot((12, 12), (9, 3)))
        fa2 = frame_after(_one_hot((12, 12), (2, 10)))
        assert not np.array_equal(fa, frame0)
        assert not np.array_equal(fa, fb)
        np.testing.assert_array_equal(fa, fa2)
        # the heat is drawn in the believed cell: its pixels changed between fa and fb
        ppc = frame0.shape[0] // h
        row_px = (h - 1 - 2) * ppc  # image row 0 is the top (highest y)
        patch = (slice(row_px + 1, row_px + ppc - 1), slice(10 * ppc + 1, 11 * ppc - 1))
        assert not np.array_equal(fa[patch], fb[patch])
        env.close()

    def test_frame_shows_the_robot(self):
        env = gym.make(PASSIVE, render_mode="rgb_array")
        env.reset(seed=0, options={"pose": (15.0, 15.0, 0.0)})
        f1 = env.render()
        env.reset(seed=0, options={"pose": (95.0, 95.0, 0.0)})
        f2 = env.render()
        assert not np.array_equal(f1, f2)
        env.close()

    def test_frame_after_a_step_marks_the_pose_the_belief_was_about(self):
        # The step moves the robot, so the frame drew the belief beside the next pose: a
        # perfect belief's peak was always one step away from the robot drawn.
        env = gym.make(PASSIVE, render_mode="rgb_array", motion="teleport")
        base = env.unwrapped
        _, info = env.reset(seed=3)
        scored = info["pose"]
        env.step(_one_hot((12, 12), tuple(info["cell"])))
        frame = env.render()
        ppc = frame.shape[0] // 12
        (u, v), = base._renderer.to_px(np.array([scored[:2]]))
        rp = max(3.0, base.world.robot_radius * ppc / base.occupancy_map.cell_size)
        ring = frame[int(round(v - rp)), int(round(u)) - 1:int(round(u)) + 2]   # top of the ring
        assert np.any(ring.max(axis=-1) < 40), "no dark ring at the scored pose"
        without = base._renderer.frame(base._pose, base.world.robot_radius, base._returns(), base._belief)
        assert not np.array_equal(frame, without)
        env.close()

    def test_render_without_mode_returns_none(self):
        env = GridLidarLocEnv()
        env.reset(seed=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert env.render() is None

    @pytest.mark.filterwarnings("ignore")
    def test_human_mode_runs_headless(self):
        env = gym.make(PASSIVE, render_mode="human")
        env.reset(seed=0)
        env.step(_uniform((12, 12)))
        assert env.render() is None
        env.close()

    def test_rgb_array_frame_is_a_writable_array_of_its_own(self):
        # It was np.asarray of the Pillow image, a read-only view: drawing on a frame
        # (frame[...] = ..., cv2.putText) raised "assignment destination is read-only".
        env = gym.make(PASSIVE, render_mode="rgb_array")
        env.reset(seed=0)
        frame = env.render()
        assert frame.flags.writeable
        before = frame.copy()
        frame[:10] = 0
        np.testing.assert_array_equal(env.render(), before)
        env.close()


# ---------------------------------------------------------------------- options
class TestOptions:
    def test_builtin_name(self):
        env = gym.make(PASSIVE, map="paper-50x50")
        obs, _ = env.reset(seed=0)
        assert obs["map"].shape == (56, 56) and env.action_space.shape == (56, 56)
        assert env.unwrapped.occupancy_map == builtin_map("paper-50x50")
        _, r, *_ = env.step(_uniform((56, 56)))
        assert r == pytest.approx(math.log(1 / 56**2))
        env.close()

    def test_occupancy_map_instance(self):
        g = np.ones((6, 8), np.uint8)
        g[1:-1, 1:-1] = 0
        m = OccupancyMap(g, cell_size=0.5, origin=(-1.0, 3.0))
        env = gym.make(PASSIVE, map=m, lidar=LidarSpec(bins=90, max_range=4.0))
        obs, info = env.reset(seed=0)
        assert env.unwrapped.occupancy_map == m
        assert obs["map"].shape == (6, 8) and obs["scan"].shape == (90,)
        x, y, _ = info["pose"]
        assert -0.5 < x < 2.5 and 3.5 < y < 5.5
        assert env.observation_space["scan"].shape == (90,)
        env.close()

    def test_file_paths(self, tmp_path):
        (tmp_path / "room.txt").write_text("######\n#....#\n#..#.#\n######\n")
        env = gym.make(PASSIVE, map=str(tmp_path / "room.txt"))
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(obs["map"][2], [1, 0, 0, 0, 0, 1])  # top text row
        env.close()
        g = np.zeros((10, 10), np.uint8)
        g[0] = 1
        np.save(tmp_path / "g.npy", g)
        env = gym.make(PASSIVE, map=tmp_path / "g.npy", map_cell_size=2.0)
        assert env.unwrapped.occupancy_map.shape == (5, 5)
        assert env.unwrapped.occupancy_map.cell_size == 2.0
        env.close()

    def test_ros_yaml_path(self, tmp_path):
        from PIL import Image

        px = np.full((8, 10), 254, np.uint8)
        px[0, :] = px[-1, :] = px[:, 0] = px[:, -1] = 0
        Image.fromarray(px).save(tmp_path / "site.pgm")
        (tmp_path / "site.yaml").write_text(
            "image: site.pgm\nresolution: 0.5\norigin: [2.0, 1.0, 0.0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
        env = gym.make(PASSIVE, map=str(tmp_path / "site.yaml"))
        m = env.unwrapped.occupancy_map
        assert m.shape == (8, 10) and m.origin == (2.0, 1.0) and m.cell_size == 0.5
        obs, _ = env.reset(seed=0)
        assert obs["map"].sum() == 2 * 10 + 2 * 6
        env.close()

    def test_lidar_dict(self):
        env = gym.make(PASSIVE, lidar={"bins": 360, "max_range": 25.0, "noise_std": 0.05})
        assert env.unwrapped.lidar == LidarSpec(bins=360, max_range=25.0, noise_std=0.05)
        obs, _ = env.reset(seed=0)
        assert obs["scan"].shape == (360,)
        assert env.observation_space["scan"].high.max() == pytest.approx(25.0)
        env.close()

    def test_observation_arrays_are_fresh(self):
        env = gym.make(PASSIVE)
        obs, _ = env.reset(seed=0)
        obs["map"][:] = 0
        obs2, *_ = env.step(_uniform((12, 12)))
        np.testing.assert_array_equal(obs2["map"], env.unwrapped.occupancy_map.grid)
        env.close()


def test_package_exports():
    for name in ("OccupancyMap", "LidarSpec", "builtin_map", "load_map", "scan_from_points"):
        assert hasattr(beliefloc_gym, name)


def test_step_before_reset_is_refused_on_the_bare_env():
    # gym.make's order wrapper refuses it; the bare env scored the belief against the pose
    # (0, 0, 0) it is built with, silently.
    from gymnasium.error import ResetNeeded

    env = GridLidarLocEnv()
    belief = np.ones(env.occupancy_map.shape)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(belief)
    env.reset(seed=0)
    assert env.step(belief)[0]["scan"].shape == (env.lidar.bins,)


def test_render_before_reset_is_refused_on_the_bare_env():
    # gym.make's order wrapper refuses it; the bare env drew the robot at the pose (0, 0, 0)
    # it is built with, in the corner of the border wall, with an empty scan.
    from gymnasium.error import ResetNeeded

    env = GridLidarLocEnv(render_mode="rgb_array")
    with pytest.raises(ResetNeeded, match="reset"):
        env.render()
    env.reset(seed=0)
    assert env.render().shape == (480, 480, 3)
    env.close()


def test_pose_density_area_env_passes_check_env_and_draws_other_poses():
    env = gym.make(PASSIVE, pose_density="area")
    gym_check_env(env.unwrapped)
    poses = {}
    for density in ("cell", "area"):
        e = gym.make(PASSIVE, pose_density=density)
        _, info = e.reset(seed=4)
        poses[density] = [info["pose"]] + [e.step(np.full((12, 12), 1.0))[4]["pose"] for _ in range(20)]
        _, again = e.reset(seed=4)
        assert again["pose"] == poses[density][0]           # seeded as ever
    assert poses["cell"] != poses["area"]


def test_a_pose_outside_the_map_says_so():
    env = gym.make(PASSIVE)
    with pytest.raises(ValueError, match=r"outside the map 'paper-10x10', which spans x in \[0, 120\)"):
        env.reset(seed=0, options={"pose": (500.0, 5.0, 0.0)})
    with pytest.raises(ValueError, match="into a wall"):
        env.reset(seed=0, options={"pose": (5.0, 5.0, 0.0)})
    with pytest.raises(TypeError, match="render_mode for the env"):
        gym.make(PASSIVE, speed=3)
