"""The EKF's products are ``ndarray.dot`` calls, which cost half what ``@`` does on 6 x 6
arrays. They must give the very doubles ``@`` gives (the pinned figures and the byte-identical
truth traces were made with ``@``): the update, the prediction and the extrapolation,
checked here bit for bit against the same formulas written with ``@``."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimator import (
    ConstantVelocityModel,
    FloatArray,
    NeighbourEstimator,
    _ExtendedKalmanFilter,
    _wrapped_residual,
    inverse_3x3,
)


def reference_update(
    x: FloatArray, p: FloatArray, z: FloatArray, h: FloatArray, hx: FloatArray, r: FloatArray
) -> dict[str, FloatArray]:
    """filterpy's update (Joseph form) written with ``@``, as the filter first was."""
    pht = p @ h.T
    s = h @ pht + r
    si = inverse_3x3(s)
    k = pht @ si
    y = _wrapped_residual(z, hx)
    x = x + k @ y
    i_kh = np.eye(6) - k @ h
    p = i_kh @ p @ i_kh.T + k @ r @ k.T
    return {"x": x, "P": p, "S": s, "SI": si, "K": k, "y": y}


def random_case(rng: np.random.Generator) -> tuple[FloatArray, ...]:
    scale = 10.0 ** rng.uniform(-4, 4)
    a = rng.normal(size=(6, 6)) * scale
    p = a @ a.T + np.eye(6) * rng.uniform(1e-6, 1.0)
    x = rng.normal(size=(6, 1)) * rng.uniform(0.1, 500.0)
    h = np.zeros((3, 6))
    h[:, :3] = rng.normal(size=(3, 3)) / rng.uniform(0.5, 200.0)
    hx = rng.normal(size=(3, 1)) * (1.0, 3.0, 1.5)
    z = hx + rng.normal(size=(3, 1)) * 0.1
    r = np.diag([rng.uniform(1e-4, 1.0), rng.uniform(1e-6, 1e-2), rng.uniform(1e-6, 1e-2)])
    return x, p, z, h, hx, r


@pytest.mark.parametrize("seed", range(20))
def test_update_is_the_update_written_with_matmul(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(200):
        x, p, z, h, hx, r = random_case(rng)
        ekf = _ExtendedKalmanFilter(dim_x=6, dim_z=3)
        ekf.x, ekf.P = x.copy(), p.copy()
        ekf.update_linearised(z, h, r, hx, _wrapped_residual)
        for name, want in reference_update(x, p, z, h, hx, r).items():
            assert np.array_equal(getattr(ekf, name), want), name


@pytest.mark.parametrize("seed", range(10))
def test_prediction_and_extrapolation_are_the_ones_written_with_matmul(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    model = ConstantVelocityModel(accel_noise_std_m_s2=float(rng.uniform(0.1, 5.0)))
    for _ in range(200):
        x, p, *_ = random_case(rng)
        dt = float(rng.uniform(1e-3, 0.5))
        f, q = model.F(dt), model.Q(dt)
        ekf = _ExtendedKalmanFilter(dim_x=6, dim_z=3)
        ekf.x, ekf.P, ekf.F, ekf.Q = x.copy(), p.copy(), f, q
        ekf.predict()
        assert np.array_equal(ekf.x, f @ x)
        assert np.array_equal(ekf.P, np.dot(f, p).dot(f.T) + q)

        estimator = NeighbourEstimator(model)
        estimator._ekf.x, estimator._ekf.P, estimator._time_s = x.copy(), p.copy(), 0.0
        estimate = estimator.predicted(dt)
        assert estimate is not None
        f, q = estimator._transition(dt)
        assert np.array_equal(np.array(estimate.state).reshape(6, 1), f @ x)
        assert np.array_equal(estimate.covariance, f @ p @ f.T + q)
