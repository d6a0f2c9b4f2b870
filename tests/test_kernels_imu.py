"""IMU: specific force and body rates from analytic states, noise and bias statistics."""

import numpy as np
import pytest

from rapid_kernels.imu import Imu, ImuParams
from rapid_kernels.shapes import quat_from_axis_angle, quat_to_matrix


def test_analytic_states_without_noise(device):
    p = ImuParams(sigma_acc=0.0, sigma_gyro=0.0, bias_acc_rw=0.0, bias_gyro_rw=0.0)
    q = np.stack([[0, 0, 0, 1.0], quat_from_axis_angle([1, 0, 0], np.pi / 2), quat_from_axis_angle([0, 0, 1], 1.0)])
    acc_w = np.array([[0, 0, 0.0], [0, 0, 0.0], [2.0, 0, 0]])
    omega = np.array([[0.1, -0.2, 0.3], [0, 0, 0], [0, 0, 1.0]])
    imu = Imu(3, params=p, device=device)
    acc, gyro = imu.sample(q, acc_w, omega)
    np.testing.assert_allclose(acc[0], [0, 0, 9.81], atol=1e-5)  # hover: +g on body z
    np.testing.assert_allclose(acc[1], [0, 9.81, 0], atol=1e-5)  # rolled 90 deg: g along body y
    want = quat_to_matrix(q[2]).T @ (acc_w[2] + [0, 0, 9.81])
    np.testing.assert_allclose(acc[2], want, atol=1e-5)
    np.testing.assert_allclose(gyro, omega, atol=1e-6)


def test_noise_and_bias_random_walk_statistics(device):
    n = 4000
    p = ImuParams(bias_acc_rw=0.0, bias_gyro_rw=0.0)
    imu = Imu(n, params=p, seed=3, device=device)
    q = np.tile([0, 0, 0, 1.0], (n, 1))
    acc, gyro = imu.sample(q, np.zeros((n, 3)), np.zeros((n, 3)))
    assert abs((acc - [0, 0, 9.81]).std() - 0.01) < 0.001 and abs(gyro.std() - 0.001) < 0.0001
    # Bias random walk: after k steps of dt the bias variance is sigma^2 * k * dt.
    walk = Imu(n, params=ImuParams(sigma_acc=0.0, sigma_gyro=0.0, bias_acc_rw=0.01, bias_gyro_rw=0.001),
               seed=5, device=device)
    for _ in range(200):
        acc, gyro = walk.sample(q, np.zeros((n, 3)), np.zeros((n, 3)))
    t = 200 / 200.0
    assert (acc - [0, 0, 9.81]).std() == pytest.approx(0.01 * np.sqrt(t), rel=0.05)
    assert gyro.std() == pytest.approx(0.001 * np.sqrt(t), rel=0.05)


def test_noise_streams_do_not_repeat_across_steps_and_drones(device):
    """The old key step * 65537 + drone made drone i at step k + 1 drone i + 65537 at step
    k, and overflowed int32 after 164 s (32768 steps) at 200 Hz. Now consecutive steps are
    independent at every drone shift, steps past 10^7 work, and a seed repeats exactly."""
    n = 70000
    p = ImuParams(bias_acc_rw=0.0, bias_gyro_rw=0.0)
    q = np.tile([0, 0, 0, 1.0], (n, 1))
    zero = np.zeros((n, 3))

    def max_shift_corr(a, b):  # as in test_kernels_depth: ~0.02 for 70,000 independent values
        a = (a - a.mean()) / a.std()
        b = (b - b.mean()) / b.std()
        m = 1 << (2 * a.size - 1).bit_length()
        return np.abs(np.fft.irfft(np.fft.rfft(a, m) * np.conj(np.fft.rfft(b, m)), m)).max() / a.size

    imu = Imu(n, params=p, seed=3, device=device)
    a0, _ = imu.sample(q, zero, zero)
    a1, _ = imu.sample(q, zero, zero)
    x0, x1 = a0[:, 0], a1[:, 0]
    assert np.mean(x1[: n - 65537] == x0[65537:]) < 0.01
    assert max_shift_corr(x0, x1) < 0.03
    np.testing.assert_array_equal(Imu(n, params=p, seed=3, device=device).sample(q, zero, zero)[0], a0)
    for step in (32768, 10**7):
        imu.step = step
        acc, gyro = imu.sample(q, zero, zero)
        assert abs(acc[:, 0].std() - 0.01) < 0.0005 and abs(gyro.std() - 0.001) < 0.00005
        assert max_shift_corr(acc[:, 0], x0) < 0.03
