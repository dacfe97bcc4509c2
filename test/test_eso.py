"""Extended state observer (core/control/eso.py): poles, exact ZOH chaining, disturbance tracking, wrap."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ductopus_ros.core.control.eso import (
    ExtendedStateObserver,
    continuous_gains,
    current_gains,
)
from ductopus_ros.core.util.frames import wrap_angle


@pytest.mark.parametrize("w_o", [10.0, 36.0, 50.0, 120.0, 400.0])
@pytest.mark.parametrize("h", [1.0 / 120.0, 1.0 / 200.0, 1.0 / 500.0])
def test_current_eso_error_poles_all_at_beta(w_o: float, h: float) -> None:
    eso = ExtendedStateObserver(w_o, b0=50.0, discretization="current")
    m = np.array(eso.error_matrix(h))
    beta = math.exp(-w_o * h)
    # characteristic polynomial of the error dynamics == (z - beta)^3, coefficient by coefficient
    np.testing.assert_allclose(np.poly(m), np.poly([beta, beta, beta]), rtol=0, atol=1e-12)
    # and the eigenvalues sit at beta (a triple root is numerically sensitive: ~eps^(1/3))
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(m)), beta, atol=2e-5)


def test_current_gains_match_the_closed_form() -> None:
    h, w_o = 0.005, 60.0
    beta = math.exp(-w_o * h)
    l1, l2, l3 = current_gains(w_o, h)
    assert l1 == pytest.approx(1 - beta ** 3, rel=1e-15)
    assert l2 == pytest.approx(1.5 / h * (1 - beta) ** 2 * (1 + beta), rel=1e-15)
    assert l3 == pytest.approx((1 - beta) ** 3 / h ** 2, rel=1e-15)
    assert continuous_gains(w_o) == (180.0, 3 * 3600.0, 216000.0)


def test_euler_eso_poles_drift_from_beta_and_go_unstable_where_current_does_not() -> None:
    h = 1.0 / 120.0
    for w_o, stable in ((20.0, True), (150.0, False)):
        eso = ExtendedStateObserver(w_o, b0=50.0, discretization="euler")
        radius = max(abs(np.linalg.eigvals(np.array(eso.error_matrix(h)))))
        assert bool(radius < 1.0) is stable, (w_o, radius)
    eso = ExtendedStateObserver(20.0, b0=50.0, discretization="euler")
    poles = np.abs(np.linalg.eigvals(np.array(eso.error_matrix(h))))
    assert max(abs(poles - math.exp(-20.0 * h))) > 0.03       # not the designed poles
    cur = ExtendedStateObserver(150.0, b0=50.0, discretization="current")
    assert max(abs(np.linalg.eigvals(np.array(cur.error_matrix(h))))) < 0.3


def test_predict_only_steps_chain_exactly_under_zoh() -> None:
    a = ExtendedStateObserver(50.0, b0=50.0)
    b = ExtendedStateObserver(50.0, b0=50.0)
    for e in (a, b):
        e.reset(0.1, -0.3, 2.0)
    a.predict(0.0123, 0.04)
    for dt in (0.002, 0.0051, 0.0052):
        b.predict(dt, 0.04)
    assert (b.z1, b.z2, b.z3) == pytest.approx((a.z1, a.z2, a.z3), abs=1e-14)
    assert b.since_correction_s == pytest.approx(0.0123, abs=1e-15)


def _plant_run(eso: ExtendedStateObserver, disturbance, t_end: float, rate_hz: float,
               jitter: float = 0.0, seed: int = 3):
    """Double integrator y'' = b0 u + f(t), integrated finely; ESO corrected at rate_hz with
    sub-steps at 2x rate (predict-only) - as the controller node runs it."""
    rng = np.random.default_rng(seed)
    b0 = eso.b0
    dt = 1e-4
    y = v = 0.0
    t = 0.0
    next_meas = 0.0
    next_pred = 0.0
    last_step = 0.0
    u_prev = 0.0
    out = []
    while t < t_end:
        u = 0.02 * math.sin(7.0 * t)     # a known, held input
        if t >= next_meas or t >= next_pred:
            eso.predict(t - last_step, u_prev)
            last_step = t
            if t >= next_meas:
                eso.correct(y)
                next_meas += (1.0 + jitter * rng.uniform(-1, 1)) / rate_hz
            next_pred = t + 0.5 / rate_hz
            u_prev = u
            out.append((t, eso.z3, disturbance(t)))
        acc = b0 * u_prev + disturbance(t)
        v += acc * dt
        y += v * dt
        t += dt
    return np.array(out)


def test_eso_tracks_step_disturbance_within_0p3s() -> None:
    eso = ExtendedStateObserver(50.0, b0=1.0 / 0.02)
    f = 5.5  # rad/s^2: 0.11 N m on 0.02 kg m^2 (a 65 g load at 0.175 m)
    rows = _plant_run(eso, lambda t: f if t >= 0.2 else 0.0, 0.8, 120.0)
    t, z3 = rows[:, 0], rows[:, 1]
    before = z3[t < 0.2]
    assert np.max(np.abs(before)) < 0.05
    settled = z3[t >= 0.5]
    assert np.max(np.abs(settled - f)) < 0.05 * f      # within 5 % after 0.3 s
    assert np.max(z3) < 1.5 * f                          # bounded overshoot


def test_eso_with_jittered_measurement_intervals_still_converges() -> None:
    eso = ExtendedStateObserver(50.0, b0=50.0)
    rows = _plant_run(eso, lambda t: -3.0, 1.0, 120.0, jitter=0.4)
    assert abs(rows[-1, 1] + 3.0) < 0.05


def test_wrapped_innovation_takes_the_short_way_across_pi() -> None:
    eso = ExtendedStateObserver(40.0, b0=33.3, wrap=True)
    eso.reset(math.pi - 0.05)
    eso.predict(1.0 / 120.0, 0.0)
    e = eso.correct(-math.pi + 0.05)
    assert e == pytest.approx(0.1, abs=1e-9)
    assert -math.pi < eso.z1 <= math.pi
    assert abs(wrap_angle(eso.z1 - (math.pi - 0.05))) < 0.1 + 1e-9
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_bad_observer_parameters_are_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="w_o"):
        ExtendedStateObserver(-1.0, 50.0)
    with pytest.raises(ValueError, match="b0"):
        ExtendedStateObserver(10.0, math.nan)
    with pytest.raises(ValueError, match="discretization"):
        ExtendedStateObserver(10.0, 50.0, "tustin")
    with pytest.raises(ValueError, match="positive"):
        current_gains(10.0, 0.0)
