"""EKF line-SLAM models: every Jacobian against central finite differences (incl. the rho < 0 flip and alpha
near +-pi), the process noise, the chi^2 quantiles and the Python/C++ config mirror."""

import dataclasses
import math

import numpy as np
import pytest

from slam_core import _core
from slam_core._cpp import cpp_field_names
from slam_core.ekf import (
    EkfConfig,
    augmentation_model,
    chi2_quantile_even,
    measurement_model,
    motion_model,
    motion_noise,
)
from slam_core.geometry import wrap_angle

EPS = 1e-6


def numeric_jacobian(f, x0, angle_rows):
    """Central differences of f at x0; rows listed in angle_rows are differenced with wrapping."""
    x0 = np.asarray(x0, float)
    f0 = np.asarray(f(x0))
    J = np.zeros((f0.size, x0.size))
    for k in range(x0.size):
        dx = np.zeros_like(x0)
        dx[k] = EPS
        d = np.asarray(f(x0 + dx)) - np.asarray(f(x0 - dx))
        for r in angle_rows:
            d[r] = wrap_angle(d[r])
        J[:, k] = d / (2 * EPS)
    return J


POSES = [(0.3, -0.2, 0.4), (1.5, 2.0, -2.9), (-1.0, 0.5, 3.1), (0.0, 0.0, -3.1)]


@pytest.mark.parametrize("x_r", POSES)
@pytest.mark.parametrize("u", [(0.2, 0.05, 0.1), (-0.1, 0.3, -0.7), (0.0, 0.0, 0.0)])
def test_motion_jacobians_match_finite_differences(x_r, u):
    x_new, J_f_x, J_f_u = motion_model(x_r, u)
    np.testing.assert_allclose(J_f_x, numeric_jacobian(lambda x: motion_model(x, u)[0], x_r, [2]), atol=1e-7)
    np.testing.assert_allclose(J_f_u, numeric_jacobian(lambda v: motion_model(x_r, v)[0], u, [2]), atol=1e-7)
    assert -np.pi < x_new[2] <= np.pi


# Lines chosen so that the predicted rho is positive, negative (flip) and alpha sits near +-pi.
LINES = [(3.0, 0.3), (0.5, 1.2), (2.0, math.pi - 1e-3), (2.0, -math.pi + 1e-3), (0.2, -2.0)]


@pytest.mark.parametrize("x_r", POSES)
@pytest.mark.parametrize("m_j", LINES)
def test_measurement_jacobians_match_finite_differences(x_r, m_j):
    z, J_h_xr, J_h_mj = measurement_model(x_r, m_j)
    c, s = math.cos(m_j[1]), math.sin(m_j[1])
    if abs(m_j[0] - x_r[0] * c - x_r[1] * s) < 1e-4:
        pytest.skip("robot on the line: h is not differentiable")
    assert z[0] >= 0.0 and -np.pi < z[1] <= np.pi
    np.testing.assert_allclose(J_h_xr, numeric_jacobian(lambda x: measurement_model(x, m_j)[0], x_r, [1]), atol=1e-6)
    np.testing.assert_allclose(J_h_mj, numeric_jacobian(lambda m: measurement_model(x_r, m)[0], m_j, [1]), atol=1e-6)


def test_measurement_flip_changes_the_rho_row_sign():
    x_r, m_j = (3.0, 0.0, 0.0), (1.0, 0.0)  # the robot is beyond the wall x = 1
    z, J_h_xr, J_h_mj = measurement_model(x_r, m_j)
    np.testing.assert_allclose(z, [2.0, math.pi], atol=1e-12)
    np.testing.assert_allclose(J_h_xr[0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(J_h_mj[0], [-1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("x_r", POSES)
@pytest.mark.parametrize("z", [(2.0, 0.4), (0.3, 2.5), (1.0, math.pi - 1e-3), (4.0, -math.pi + 2e-3)])
def test_augmentation_jacobians_match_finite_differences(x_r, z):
    m, J_g_xr, J_g_z = augmentation_model(x_r, z)
    assert m[0] >= 0.0 and -np.pi < m[1] <= np.pi
    np.testing.assert_allclose(J_g_xr, numeric_jacobian(lambda x: augmentation_model(x, z)[0], x_r, [1]), atol=1e-6)
    np.testing.assert_allclose(J_g_z, numeric_jacobian(lambda v: augmentation_model(x_r, v)[0], z, [1]), atol=1e-6)
    # g inverts h.
    z_back = measurement_model(x_r, m)[0]
    np.testing.assert_allclose([z_back[0], wrap_angle(z_back[1] - z[1])], [z[0], 0.0], atol=1e-9)


def test_augmentation_flip_when_the_map_rho_is_negative():
    m, J_g_xr, _ = augmentation_model((-3.0, 0.0, 0.0), (1.0, 0.0))  # wall at map x = -2
    np.testing.assert_allclose(m, [2.0, math.pi], atol=1e-12)
    np.testing.assert_allclose(J_g_xr[0, :2], [-1.0, 0.0], atol=1e-12)


def test_process_noise_is_proportional_to_motion():
    cfg = EkfConfig(motion_k_d=0.02, motion_k_theta=0.05, motion_k_d_theta=0.003)
    np.testing.assert_array_equal(motion_noise(cfg, (0.0, 0.0, 0.0)), np.zeros((3, 3)))
    np.testing.assert_allclose(
        np.diag(motion_noise(cfg, (0.3, 0.4, -0.2))), [0.02 * 0.5, 0.02 * 0.5, 0.05 * 0.2 + 0.003 * 0.5]
    )
    np.testing.assert_allclose(motion_noise(cfg, (0.6, 0.8, 0.4)), 2 * motion_noise(cfg, (0.3, 0.4, 0.2)))


def test_chi2_quantiles():
    assert chi2_quantile_even(2, 0.95) == pytest.approx(5.991, abs=1e-3)
    assert chi2_quantile_even(2, 0.99) == pytest.approx(9.210, abs=1e-3)
    assert chi2_quantile_even(2, 0.95) == pytest.approx(-2 * math.log(0.05), rel=1e-12)
    scipy_stats = pytest.importorskip("scipy.stats")
    for dof in (4, 6, 10, 20):
        assert chi2_quantile_even(dof, 0.95) == pytest.approx(scipy_stats.chi2.ppf(0.95, dof), rel=1e-8)


def test_python_and_cpp_config_fields_match():
    py_names = sorted(f.name for f in dataclasses.fields(EkfConfig))
    assert py_names == cpp_field_names(_core.EkfConfig)
    cpp = EkfConfig(gate_confidence=0.99, association="jcbb", measurement_noise="constant").to_cpp()
    assert cpp.gate_confidence == 0.99
    assert cpp.association == _core.Association.jcbb
    assert cpp.measurement_noise == _core.MeasurementNoise.constant


def test_cpp_defaults_equal_python_defaults():
    cpp = _core.EkfConfig()
    for f in dataclasses.fields(EkfConfig):
        if f.name in ("association", "measurement_noise"):
            continue
        assert getattr(cpp, f.name) == pytest.approx(f.default), f.name
    assert cpp.association == _core.Association.nearest_neighbour
    assert cpp.measurement_noise == _core.MeasurementNoise.line
