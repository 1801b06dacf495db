"""The acceleration observer's contract (apest.core.observer): what it refuses, with
the message, what it accepts at the edges, and the parameters it keeps."""

from __future__ import annotations

import math

import pytest

from apest.core.observer import AccelerationObserver, steady_state


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, 1.0, 1.0), r"^dt, q and r must be > 0, got 0.0, 1.0, 1.0$"),
        ((0.01, 0.0, 1.0), r"^dt, q and r must be > 0, got 0.01, 0.0, 1.0$"),
        ((0.01, 1.0, 0.0), r"^dt, q and r must be > 0, got 0.01, 1.0, 0.0$"),
        ((-0.01, 1.0, 1.0), r"got -0.01"),
    ],
)
def test_steady_state_refuses_what_is_not_positive(args: tuple[float, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        steady_state(*args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, r"^dt and jerk_psd must be > 0, got 0.0, 0.002$"),
        ({"jerk_psd": 0.0}, r"^dt and jerk_psd must be > 0, got 0.01, 0.0$"),
        ({"dt": -1.0, "jerk_psd": 1.0}, r"^dt and jerk_psd must be > 0"),
        ({"speed_noise_kmh": -0.01}, r"^speed_noise_kmh and quantum_kmh must be >= 0$"),
        ({"quantum_kmh": -0.01}, r"^speed_noise_kmh and quantum_kmh must be >= 0$"),
        ({"noise_window": 0}, r"^need 0 <= dt_tol < 1 and noise_window >= 1, got 0.5$"),
        ({"dt_tol": 1.0}, r"^need 0 <= dt_tol < 1 and noise_window >= 1, got 1.0$"),
    ],
)
def test_the_observer_refuses_with_the_reason(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        AccelerationObserver(**kwargs)  # type: ignore[arg-type]


def test_the_observer_accepts_the_edges_and_keeps_its_parameters() -> None:
    obs = AccelerationObserver()
    assert (obs.dt, obs.jerk_psd) == (0.01, 0.002)
    r = (0.03 / 3.6) ** 2 + (1.0 / 256.0 / 3.6) ** 2 / 12.0
    assert obs.r == pytest.approx(r, rel=1e-15)
    # no noise and no quantum: R is kept at (1e-6 km/h)^2, in m/s
    exact = AccelerationObserver(speed_noise_kmh=0.0, quantum_kmh=0.0, noise_window=1)
    assert exact.r == pytest.approx((1e-6 / 3.6) ** 2, rel=1e-12)
    assert math.isfinite(exact.noise_std) and exact.gain[0] > 0.0
