"""One Euro filter (core/filters.py): the paper's algorithm, jitter vs lag, quaternions, batches."""

import math

import numpy as np
import pytest

from toolpuppet.core.filters import (OneEuroFilter, OneEuroParams, OneEuroPose, OneEuroQuatFilter,
                                     smoothing_factor)
from toolpuppet.core.rotations import quat_angle, quat_from_rotvec, quat_mul, quat_normalize


def reference_one_euro(xs, ts, min_cutoff, beta, d_cutoff):
    """Scalar One Euro written from Casiez et al. 2012's pseudocode, independently of the module."""
    def alpha(cutoff, te):
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / te)
    out, x_prev, dx_prev, t_prev = [], None, 0.0, None
    for x, t in zip(xs, ts):
        if x_prev is None:
            x_prev, t_prev = x, t
            out.append(x)
            continue
        te = t - t_prev
        dx = (x - x_prev) / te
        edx = dx_prev + alpha(d_cutoff, te) * (dx - dx_prev)
        cutoff = min_cutoff + beta * abs(edx)
        x_hat = x_prev + alpha(cutoff, te) * (x - x_prev)
        out.append(x_hat)
        x_prev, dx_prev, t_prev = x_hat, edx, t
    return np.array(out)


def test_smoothing_factor_is_the_first_order_low_pass():
    # α = 1 / (1 + τ/Δt), τ = 1 / (2π f_c): the paper's form.
    for fc, dt in [(1.0, 0.01), (5.0, 1 / 60), (0.3, 0.2)]:
        tau = 1 / (2 * math.pi * fc)
        assert smoothing_factor(dt, fc) == pytest.approx(1 / (1 + tau / dt))


def test_matches_the_papers_algorithm_per_coordinate():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.005, 0.02, 400))
    x = np.sin(3 * t) + rng.normal(0, 0.02, t.size)
    f = OneEuroFilter(OneEuroParams(1.2, 0.7, 1.0), vector=False)
    got = f.filter_sequence(x[:, None], t)[:, 0]
    np.testing.assert_allclose(got, reference_one_euro(x, t, 1.2, 0.7, 1.0), rtol=0, atol=1e-12)


def test_constant_signal_passes_unchanged():
    f = OneEuroFilter(OneEuroParams(1.0, 0.5))
    y = f.filter_sequence(np.tile([0.3, -0.2, 1.1], (50, 1)), np.arange(50) / 100)
    np.testing.assert_allclose(y, np.tile([0.3, -0.2, 1.1], (50, 1)), atol=1e-15)


def test_jitter_reduced_at_rest_and_lag_small_when_fast():
    rng = np.random.default_rng(2)
    t = np.arange(0, 4, 0.01)
    still = rng.normal(0, 0.002, (t.size, 3))
    f = OneEuroFilter(OneEuroParams(1.0, 2.0))
    y = f.filter_sequence(still, t)[100:]
    assert y.std() < 0.25 * still[100:].std()
    # A fast ramp (1 m/s): the One Euro lags far less than a fixed low-pass at min_cutoff.
    ramp = np.stack([t, 0 * t, 0 * t], -1)
    lag_euro = ramp[-1, 0] - OneEuroFilter(OneEuroParams(1.0, 2.0)).filter_sequence(ramp, t)[-1, 0]
    lag_lowpass = ramp[-1, 0] - OneEuroFilter(OneEuroParams(1.0, 0.0)).filter_sequence(ramp, t)[-1, 0]
    assert lag_euro < 0.2 * lag_lowpass


def test_batched_channels_equal_separate_filters():
    rng = np.random.default_rng(3)
    t = np.arange(100) / 60
    x = rng.normal(size=(100, 4, 3)).cumsum(0) * 0.01
    both = OneEuroFilter(OneEuroParams(1.5, 0.8)).filter_sequence(x, t)
    for k in range(4):
        one = OneEuroFilter(OneEuroParams(1.5, 0.8)).filter_sequence(x[:, k], t)
        np.testing.assert_allclose(both[:, k], one, atol=1e-14)


def test_repeated_timestamp_keeps_the_estimate():
    f = OneEuroFilter()
    f([0.0], 0.0)
    a = f([1.0], 0.1)
    assert np.array_equal(f([5.0], 0.1), a)


def test_bad_parameters_rejected():
    with pytest.raises(ValueError):
        OneEuroParams(min_cutoff=0.0)
    with pytest.raises(ValueError):
        OneEuroParams(beta=-1.0)


def test_quaternion_filter_unit_smooth_and_tracks():
    rng = np.random.default_rng(4)
    t = np.arange(0, 4, 0.01)
    angle = np.where(t < 2.0, 0.0, 1.5 * (t - 2.0))                           # still, then 1.5 rad/s about z
    true = quat_from_rotvec(np.stack([0 * t, 0 * t, angle], -1))
    noisy = quat_normalize(quat_mul(true, quat_from_rotvec(rng.normal(0, np.radians(0.5), (t.size, 3)))))
    noisy[::7] *= -1.0                                                         # sign flips are the same rotation
    f = OneEuroQuatFilter(OneEuroParams(1.0, 3.0))
    y = f.filter_sequence(noisy, t)
    np.testing.assert_allclose(np.linalg.norm(y, axis=-1), 1.0, atol=1e-12)
    rest = slice(50, 200)
    assert quat_angle(y, true)[rest].mean() < 0.4 * quat_angle(noisy, true)[rest].mean()   # jitter gone at rest
    assert np.degrees(quat_angle(y, true)[250:].max()) < 5.0                # little lag at 86 deg/s
    step = np.degrees(quat_angle(y[1:], y[:-1]))
    assert step.max() < 3.0                                                  # no jumps from the sign flips


def test_pose_filter_filters_both():
    f = OneEuroPose(OneEuroParams(1.0, 1.0), OneEuroParams(1.0, 0.3))
    p, q = f([0, 0, 0], [0, 0, 0, 1], 0.0)
    p, q = f([0.1, 0, 0], quat_from_rotvec(np.array([0, 0, 0.2])), 0.01)
    assert 0 < p[0] < 0.1 and 0 < quat_angle(q, np.array([0, 0, 0, 1.0])) < 0.2
