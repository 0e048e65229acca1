"""The shared argument checks of beliefloc_gym.checks."""

from __future__ import annotations

import numpy as np
import pytest

from beliefloc_gym.checks import real_array


class _GradTensor:
    """Duck-types a torch tensor in autograd: numpy may not read it, ``detach()`` gives its values."""

    requires_grad = True

    def __init__(self, values):
        self.values = np.asarray(values)

    def __array__(self, dtype=None, copy=None):
        raise RuntimeError("Can't call numpy() on Tensor that requires grad. Use tensor.detach().numpy() instead.")

    def detach(self):
        return self.values


def test_a_tensor_that_requires_grad_is_read_detached():
    out = real_array(_GradTensor([[1, 2], [3, 4]]), "belief must be a numeric array")
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [[1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(TypeError, match="belief must be a numeric array, got ndarray of dtype <U1"):
        real_array(_GradTensor(["1"]), "belief must be a numeric array")   # its values are checked too


def test_torch_tensors_that_require_grad():
    torch = pytest.importorskip("torch")
    t = torch.tensor([[0.25, 0.75]], requires_grad=True)   # was torch's raw RuntimeError
    np.testing.assert_array_equal(real_array(t, "x"), [[0.25, 0.75]])
    np.testing.assert_array_equal(real_array(t * 2, "x"), [[0.5, 1.5]])     # a non-leaf tensor
    np.testing.assert_array_equal(real_array(torch.ones(3, dtype=torch.float64, requires_grad=True), "x"),
                                  np.ones(3))
    with pytest.raises(TypeError, match="x, got"):
        real_array(torch.tensor([1j], requires_grad=True), "x")            # complex stays refused


def test_checks_does_not_import_torch():
    import ast

    import beliefloc_gym.checks as checks

    with open(checks.__file__, encoding="utf-8") as f:
        tree = ast.parse(f.read())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "torch" not in imported


def test_plain_arrays_are_returned_as_they_are():
    a = np.arange(6.0).reshape(2, 3)
    assert real_array(a, "x") is a                   # float64: no copy on the per-step path
    assert real_array(a.astype(np.float32), "x").dtype == np.float64


def test_masked_arrays_with_masked_entries_are_refused():
    # np.asarray reads the values under the mask as data: a masked bin became a return.
    scan = np.ma.masked_array([1.0, 99.0, 2.0], mask=[False, True, False])
    with pytest.raises(TypeError, match=r"scan, got a masked array with 1 masked entries: fill them"):
        real_array(scan, "scan")
    np.testing.assert_array_equal(real_array(scan.filled(-1.0), "scan"), [1.0, -1.0, 2.0])
    np.testing.assert_array_equal(real_array(np.ma.masked_array([1.0, 2.0]), "scan"), [1.0, 2.0])  # none masked


def test_masked_scans_and_beliefs_are_refused_by_the_public_api():
    import localizers
    from beliefloc_gym import LidarSpec, builtin_map, metrics

    m, spec = builtin_map("paper-10x10"), LidarSpec(rays=16, bins=8, max_range=10.0)
    loc = localizers.make("uniform")
    loc.reset(m, spec)
    scan = np.ma.masked_array(np.full(8, 3.0), mask=np.arange(8) == 2)
    with pytest.raises(TypeError, match="masked array with 1 masked"):
        loc.update(scan)
    belief = np.ma.masked_array(np.ones(m.shape), mask=np.zeros(m.shape, bool))
    belief.mask[0, 0] = True
    with pytest.raises(TypeError, match="masked array with 1 masked"):
        metrics.score(belief, (1, 1))


def test_ints_beyond_the_float_range_are_out_of_range_not_an_overflow():
    # float(10**400) raises OverflowError: check_real let it escape, and a ROS YAML with
    # "resolution: 1000...0" escaped load_ros_map's "malformed field" ValueError with it.
    from fractions import Fraction

    from beliefloc_gym.checks import check_real, yaml_number

    for huge in (10**400, -(10**400), Fraction(10**400, 3)):
        with pytest.raises(ValueError, match=r"cell_size must be a finite number of metres > 0\.0, got"):
            check_real("cell_size", huge, 0.0, low_open=True, unit="metres")
        assert yaml_number(huge) is None
    assert check_real("x", 10**300) == 1e300 and yaml_number(10**300) == 1e300
