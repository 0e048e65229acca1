"""The Localizer plugin API: base-class validation, registry, entry points, module:Class."""

import sys
import textwrap
from importlib.metadata import EntryPoint

import gymnasium as gym
import numpy as np
import pytest

import localizers
from beliefloc_gym import LidarSpec, OccupancyMap, builtin_map
from localizers import registry


class Peaked(localizers.Localizer):
    """Puts all mass on one fixed cell (to test normalization and scoring)."""

    name = "peaked"

    def __init__(self, cell=(1, 1)):
        super().__init__()
        self.cell = cell

    def _reset(self, occupancy_map, spec):
        return np.ones(occupancy_map.shape)

    def _update(self, scan, odometry):
        b = np.zeros(self.map.shape)
        b[self.cell] = 5.0
        return b


@pytest.fixture
def m():
    return builtin_map("paper-10x10")


def test_uniform_prior_and_update_are_normalized_and_zero_on_walls(m):
    loc = localizers.make("uniform")
    prior = loc.reset(m, LidarSpec())
    assert prior.shape == m.shape
    assert prior.sum() == pytest.approx(1.0)
    assert np.all(prior[m.grid == 1] == 0)
    np.testing.assert_allclose(prior[m.free_mask], 1.0 / m.n_free)
    b = loc.update(np.full(720, -1.0, np.float32))
    np.testing.assert_array_equal(b, prior)
    batch = loc.update_batch(np.full((3, 720), -1.0))
    assert batch.shape == (3,) + m.shape
    np.testing.assert_allclose(batch.sum(axis=(1, 2)), 1.0)


def test_base_normalizes_and_masks_the_subclass_output(m):
    loc = Peaked(cell=(1, 1))
    loc.reset(m, None)
    b = loc.update(np.full(720, -1.0))
    assert b[1, 1] == pytest.approx(1.0) and b.sum() == pytest.approx(1.0)
    wall = Peaked(cell=(0, 0))  # all mass on a wall: nothing left -> uniform over free cells
    wall.reset(m, None)
    np.testing.assert_allclose(wall.update(np.full(720, -1.0))[m.free_mask], 1.0 / m.n_free)


@pytest.mark.parametrize(
    "scan, match",
    [
        (np.zeros(719), r"shape \(720,\)"),
        (np.full(720, np.nan), "NaN or inf"),
        (np.full(720, np.inf), "NaN or inf"),
        (np.full(720, -3.0), "-1 \\(no return\\)"),
        (np.full(720, 11.0), "ranges in"),
        ("not a scan", "numeric array"),
        (np.full(720, 1 + 1j), "numeric array.*complex"),     # numpy would drop the imaginary part
        (np.full(720, "1.0"), "numeric array"),               # and parse the text
        (np.ones(720, bool), "booleans"),                     # read as 1 m in every bin
        ([True] * 720, "booleans"),
    ],
)
def test_bad_scans_raise(m, scan, match):
    loc = localizers.make("uniform")
    loc.reset(m, LidarSpec())
    with pytest.raises((ValueError, TypeError), match=match):
        loc.update(scan)


@pytest.mark.parametrize("odom", [np.zeros(2), np.zeros((3, 1)), [0.0, np.nan, 0.0], [0.1j, 0, 0], ["1", 0, 0],
                                  np.ones(3, bool), (True, False, False)])
def test_bad_odometry_raises(m, odom):
    loc = localizers.make("uniform")
    loc.reset(m, LidarSpec())
    with pytest.raises((ValueError, TypeError), match="odometry"):
        loc.update(np.full(720, -1.0), odometry=odom)


def test_update_before_reset_and_bad_reset():
    loc = localizers.make("uniform")
    with pytest.raises(RuntimeError, match="before reset"):
        loc.update(np.full(720, -1.0))
    with pytest.raises(TypeError, match="OccupancyMap"):
        loc.reset(np.zeros((3, 3)), LidarSpec())


@pytest.mark.parametrize("bad", [np.inf, np.nan, -1.0])
def test_non_finite_or_negative_output_is_caught(m, bad):
    class Broken(Peaked):
        def _update(self, scan, odometry):
            b = np.ones(m.shape)
            b[np.nonzero(m.free_mask)[0][0], np.nonzero(m.free_mask)[1][0]] = bad
            return b

    loc = Broken()
    loc.reset(m, None)
    with pytest.raises(ValueError, match="NaN, inf or negative"):
        loc.update(np.full(720, -1.0))


def test_complex_output_is_caught(m):
    class Complex(Peaked):
        def _update(self, scan, odometry):
            return np.ones(m.shape) * (1 + 1j)

    loc = Complex()
    loc.reset(m, None)
    with pytest.raises(TypeError, match="numeric belief.*complex"):
        loc.update(np.full(720, -1.0))


def test_an_overflowing_sum_keeps_the_belief():
    """Finite weights whose sum overflows are a belief too (it became uniform)."""
    free = np.ones((2, 2), bool)
    b = localizers.normalize_belief(np.array([[1e308, 1e308], [0.0, 0.0]]), free)
    np.testing.assert_array_equal(b, [[0.5, 0.5], [0.0, 0.0]])
    np.testing.assert_array_equal(localizers.normalize_belief(np.zeros((2, 2)), free), 0.25)


@pytest.mark.parametrize("belief", [1.0, np.ones(3), np.ones((2, 3)), np.ones((3, 2, 3))])
def test_normalize_belief_refuses_a_belief_of_another_shape_than_its_mask(belief):
    # np.where broadcast a scalar or one row over the whole map
    with pytest.raises(ValueError, match=r"expected one \(H, W\) shape for both"):
        localizers.normalize_belief(belief, np.ones((2, 3), bool) if np.ndim(belief) != 2 else np.ones((3, 3), bool))


@pytest.mark.parametrize("name", ["uniform", "markov"])
def test_update_batch_of_no_scans_and_independent_of_returned_arrays(m, name):
    loc = localizers.make(name)
    loc.reset(m, LidarSpec())
    assert loc.update_batch(np.zeros((0, 720))).shape == (0,) + m.shape
    b = loc.update(np.full(720, -1.0))
    want = b.copy()
    b *= -1.0                                      # the caller's array, the caller's business
    np.testing.assert_array_equal(loc.update_batch(np.full((2, 720), -1.0))[1], want)


def test_wrong_output_shape_is_caught(m):
    class Broken(Peaked):
        def _update(self, scan, odometry):
            return np.ones((2, 2))

    loc = Broken()
    loc.reset(m, None)
    with pytest.raises(ValueError, match="shape"):
        loc.update(np.full(720, -1.0))


def test_register_make_available_and_duplicates():
    localizers.register("test-peaked", Peaked, overwrite=True)
    assert "test-peaked" in localizers.available()
    loc = localizers.make("test-peaked", cell=(2, 3))
    assert isinstance(loc, Peaked) and loc.cell == (2, 3)
    with pytest.raises(ValueError, match="already registered"):
        localizers.register("test-peaked", Peaked)
    with pytest.raises(TypeError):
        localizers.register("bad", 42)


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ValueError, match="unknown localizer 'no-such'.*uniform"):
        localizers.make("no-such")


def test_a_spec_string_given_to_make_says_how_to_pass_options():
    # the README's tables and the CLI write "markov[mode=beam,headings=8]"; make() takes keywords
    with pytest.raises(ValueError, match=r"command line's syntax.*localizers.make\('markov', key=value.*build_localizer"):
        localizers.make("markov[mode=beam,headings=8]")
    from beliefloc_gym.evaluation import build_localizer

    label, loc = build_localizer("markov[mode=beam,headings=8]")
    assert label == "markov[mode=beam,headings=8]" and loc.name.startswith("markov")


def test_factory_must_build_a_localizer():
    localizers.register("test-not-a-loc", lambda: object(), overwrite=True)
    with pytest.raises(TypeError, match="not a localizers.Localizer"):
        localizers.make("test-not-a-loc")


def test_module_colon_class_path(tmp_path, monkeypatch, m):
    (tmp_path / "my_plugin_mod.py").write_text(textwrap.dedent("""
        import numpy as np
        import localizers

        class Mine(localizers.Localizer):
            name = "mine"
            def _reset(self, occupancy_map, spec):
                return occupancy_map.free_mask.astype(float)
            def _update(self, scan, odometry):
                return self.map.free_mask.astype(float)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    loc = localizers.make("my_plugin_mod:Mine")
    assert loc.name == "mine"
    assert loc.reset(m, None).sum() == pytest.approx(1.0)
    with pytest.raises(ImportError, match="my_plugin_mod:Nope"):
        localizers.make("my_plugin_mod:Nope")
    # a path is a way to reach a class, not a registered name (a failed one was listed and
    # then needed overwrite=True to register)
    with pytest.raises(TypeError, match="not a localizers.Localizer"):
        localizers.make("os:getcwd")
    assert not any(":" in name for name in localizers.available())
    localizers.register("os:getcwd", lambda: localizers.make("uniform"))   # no overwrite needed
    assert localizers.make("os:getcwd").name == "uniform"
    sys.modules.pop("my_plugin_mod", None)


def test_entry_point_plugins_load_lazily_and_failures_name_the_plugin(monkeypatch, tmp_path, m):
    (tmp_path / "good_ep_plugin.py").write_text(textwrap.dedent("""
        import localizers
        LOADED = True
        class Good(localizers.Localizer):
            name = "good"
            def _reset(self, occupancy_map, spec):
                return occupancy_map.free_mask.astype(float)
            def _update(self, scan, odometry):
                return self.map.free_mask.astype(float)
    """))
    (tmp_path / "broken_ep_plugin.py").write_text("raise RuntimeError('boom at import')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = {
        "good-ep": EntryPoint("good-ep", "good_ep_plugin:Good", registry.ENTRY_POINT_GROUP),
        "broken-ep": EntryPoint("broken-ep", "broken_ep_plugin:X", registry.ENTRY_POINT_GROUP),
    }
    monkeypatch.setattr(registry, "_entry_points", lambda: eps)
    assert {"good-ep", "broken-ep"} <= set(localizers.available())
    assert "good_ep_plugin" not in sys.modules  # listing does not import
    assert localizers.make("good-ep").name == "good"
    with pytest.raises(ImportError, match="plugin 'broken-ep'.*boom at import"):
        localizers.make("broken-ep")
    for mod in ("good_ep_plugin", "broken_ep_plugin"):
        sys.modules.pop(mod, None)


def test_scoring_a_localizer_on_the_env():
    env = gym.make("GridLidarLoc-v0")
    obs, info = env.reset(seed=1)
    loc = localizers.make("uniform")
    loc.reset(env.unwrapped.occupancy_map, env.unwrapped.lidar)
    obs, reward, *_ , info = env.step(loc.update(obs["scan"]))
    assert reward == pytest.approx(np.log(1.0 / env.unwrapped.occupancy_map.n_free))


def test_tiny_map_roundtrip():
    m = OccupancyMap(np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]]), cell_size=1.0)
    loc = localizers.make("uniform")
    assert loc.reset(m, LidarSpec(bins=8, max_range=2.0))[1, 1] == 1.0


def test_real_array_takes_every_real_number_type_and_refuses_overflow():
    import decimal
    import fractions

    from beliefloc_gym.checks import real_array

    np.testing.assert_array_equal(real_array([decimal.Decimal("1.5"), fractions.Fraction(1, 2), 2, True], "x"),
                                  [1.5, 0.5, 2.0, 1.0])
    with pytest.raises(ValueError, match="float64 range"):            # was a raw OverflowError
        real_array([10 ** 400], "x must be numeric")


def test_a_localizer_without_a_name_of_its_own_takes_its_registry_name():
    class Nameless(localizers.Localizer):
        def _reset(self, m, spec):
            return None

        def _update(self, scan, odometry):
            return np.ones(self.map.shape)

    localizers.register("nameless-test", Nameless)
    try:
        assert localizers.make("nameless-test").name == "nameless-test"     # it said "localizer"
    finally:
        localizers.registry._REGISTERED.pop("nameless-test", None)


def test_check_scan_turns_readings_below_the_min_range_into_no_return():
    """One place for the sensor's convention: a return below min_range is dropped, so every
    localizer sees -1 there (the beam model scored it as a range on top of the -1 term's
    P(z < r0); paper mode and the networks as a range). The caller's scan is not changed."""
    spec = LidarSpec(bins=6, max_range=5.0, min_range=0.5)
    scan = np.array([0.0, 0.3, 0.5 * (1 - 1e-7), 0.5, 4.0, -1.0], dtype=np.float32)
    before = scan.copy()
    want = scan.astype(np.float64)
    want[:2] = -1.0                                     # 0.5 (1 - 1e-7) is within the float32 slack
    np.testing.assert_array_equal(localizers.check_scan(scan, spec), want)
    np.testing.assert_array_equal(scan, before)
    got = localizers.check_scans(np.stack([scan, scan]), spec)
    assert got.shape == (2, 6) and np.all(got[:, :2] == -1.0)
    plain = np.array([0.0, 0.3, 1.0, 2.0, 4.0, -1.0])
    np.testing.assert_array_equal(localizers.check_scan(plain, LidarSpec(bins=6, max_range=5.0)), plain)


def test_an_unknown_option_names_the_localizer_and_its_options():
    # it was Python's "Localizer.__init__() got an unexpected keyword argument 'sigma'"
    with pytest.raises(TypeError, match=r"localizer 'uniform' got an unexpected keyword argument 'sigma'; "
                                        r"valid: none"):
        localizers.make("uniform", sigma=1.0)
    localizers.register("test-peaked-opts", Peaked, overwrite=True)
    try:
        with pytest.raises(TypeError, match=r"'test-peaked-opts' got unexpected keyword arguments 'a', 'b'; "
                                            r"valid: \['cell'\]"):
            localizers.make("test-peaked-opts", b=1, a=2)
        assert localizers.make("test-peaked-opts", cell=(2, 2)).cell == (2, 2)
    finally:
        localizers.registry._REGISTERED.pop("test-peaked-opts", None)
    with pytest.raises(TypeError, match="unexpected option 'foo'; valid:.*headings"):   # markov's own check
        localizers.make("markov", foo=1)


@pytest.mark.parametrize("args", [(np.zeros((3, 3)), None), (None, {"bins": 0}), (None, {"no_such_field": 1})])
def test_a_reset_refused_for_its_arguments_unbinds_the_localizer_too(m, args):
    # as one that fails in _reset does (NotResetError: "or after a reset that failed"); it kept
    # answering scans with the map and sensor of the reset before
    loc = localizers.make("uniform")
    loc.reset(m, LidarSpec())
    with pytest.raises((TypeError, ValueError)):
        loc.reset(m if args[0] is None else args[0], args[1])
    with pytest.raises(localizers.NotResetError, match="after a reset that failed"):
        loc.update(np.full(720, -1.0))
    assert loc.map is None and loc.spec is None and loc.belief is None
