"""Parameters of the estimator core: plain frozen data, no I/O.

:mod:`apest.config` builds these from the TOML file; the core only ever sees them.
Each field's meaning and default is documented in ``docs/configuration.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Side = Literal["left", "right"]


@dataclass(frozen=True, slots=True)
class WheelSpec:
    """A braked wheel: its name (FL, FR, ...), axle number from the front, side, and
    whether the driveline drives it (its slip then carries the driveline torque)."""

    name: str
    axle: int
    side: Side
    driven: bool = False


DEFAULT_WHEELS: tuple[WheelSpec, ...] = (
    WheelSpec("FL", 1, "left"),
    WheelSpec("FR", 1, "right"),
    WheelSpec("RL", 2, "left", driven=True),
    WheelSpec("RR", 2, "right", driven=True),
)


@dataclass(frozen=True, slots=True)
class DerivativeParams:
    """Acceleration from wheel speed (thesis ch. 6.2, eq. 36).

    ``h`` is the half step in samples; ``use_timestamps`` divides by the actual
    time between the two speed samples instead of ``2 h dt`` (identical for
    regular sampling, robust to frame jitter and repeated frames).
    """

    method: Literal["symmetric", "observer"] = "symmetric"
    h: int = 50
    use_timestamps: bool = True
    # the observer (apest.core.observer, docs/observer.md): jerk spectral density,
    # speed noise, and how long a disturbance stays in its output (its memory)
    jerk_psd: float = 0.002
    speed_noise_kmh: float = 0.03
    observer_memory_s: float = 0.6


@dataclass(frozen=True, slots=True)
class ReferenceParams:
    """Pre-braking reference (ch. 7.3.3): rolling window and the minimum needed."""

    window: int = 200
    min_samples: int = 100
    # m/s^2: floor of the standard deviation, about the resolution of the h = 50
    # difference of 1/256 km/h speeds (0.0011 m/s^2), so that quantisation steps of
    # a noise-free signal do not look like deviations (and nothing divides by zero)
    min_std: float = 1e-3


@dataclass(frozen=True, slots=True)
class WecoParams:
    """Western Electric rules (ch. 5); the thesis's modified set is rules 1 and 3."""

    rules: tuple[int, ...] = (1, 3)
    side: Literal["both", "lower"] = "both"


@dataclass(frozen=True, slots=True)
class DetectorParams:
    """What finds the point of deviation: the WECO rules (ch. 5) or a lower CUSUM.

    The CUSUM's threshold is calibrated for ``arl0`` samples between false alarms,
    with ``variance_factor`` correcting for the autocorrelation of the
    acceleration (docs/observer.md); its point of deviation is its change estimate.
    """

    method: Literal["weco", "cusum"] = "weco"
    cusum_k: float = 0.5
    cusum_arl0: float = 10_000.0
    cusum_variance_factor: float = 1.5


@dataclass(frozen=True, slots=True)
class EventParams:
    """When a braking event counts (ch. 2.1's simplifications as gates)."""

    pressure_threshold_bar: float = 0.0
    speed_min_kmh: float = 10.0
    speed_max_kmh: float = 100.0
    turning_max_ratio: float = 0.02  # |v_left - v_right| / mean on the wheel's axle
    accelerator_max_pct: float = 0.0
    require_clutch_open: bool = False
    vehicle_braking_freezes_reference: bool = False


@dataclass(frozen=True, slots=True)
class OnsetParams:
    """How an event's observation is taken (see :mod:`apest.core.onset_fit`).

    ``deviation``: the aligned pressure at the point of deviation (thesis ch. 8);
    ``fit``: the joint slip hinge fit over the whole event.
    """

    method: Literal["deviation", "fit"] = "deviation"
    pre_s: float = 3.0  # free-rolling samples before the first pressure rise
    p_hi_bar: float = 1.2  # fit up to this pressure (the brake stays linear)
    downsample: int = 4  # average blocks of this many samples (100 -> 25 Hz)
    coarse_step_bar: float = 0.02
    fine_step_bar: float = 0.002
    sweeps: int = 3
    min_above_s: float = 0.2  # the wheel must be above its onset this long in the window
    min_rise_bar: float = 0.1  # ... and reach this far above it (a pedal touch does not)
    min_evidence: float = 25.0  # residual reduction by the wheel's brake, in noise variances
    variance_inflation: float = 2.0  # residuals are not quite white
    body_weight: float = 3.0  # weight of the body-speed stream against the relative ones
    buffer_s: float = 30.0  # raw samples kept for the fit (longer events are rejected)
    #: the slip of a wheel follows its axle's load as it shifts forward under braking
    #: (F2'); the truck's centre-of-gravity height over its wheelbase and the front
    #: axle's share of the static load set by how much
    load_transfer: bool = False
    cg_height_over_wheelbase: float = 0.3
    front_axle_share: float = 0.4
    #: each wheel's lag between its pressure signal and its slip (F8): probed this far
    #: either side of the wheel's current estimate at every fit, 0 to not learn it
    lag_probe_s: float = 0.0
    lag_max_s: float = 0.12  # a learned lag stays within +-this
    lag_prior_s: float = 0.03  # the prior's spread around no lag
    lag_memory: float = 0.99  # a fit's weight in the lag estimate decays by this per fit
    lag_dead_zone_s: float = 0.0  # a learned lag is applied less this much (0 inside it)
    #: how the fit applies a wheel's learned lag: "delay", all of it a delay of the
    #: pressure signal (F8); "force", a positive lag the force's first-order build-up
    #: behind the pressure (F9), a negative one the pressure's delay
    lag_model: Literal["delay", "force"] = "delay"
    #: the fit's window runs at least this long from the first pressure rise, past
    #: ``p_hi_bar`` if need be (a fast application reaches it a few blocks after its onset)
    min_window_s: float = 0.0
    #: the fit takes the application only, up to where a pressure has fallen this far
    #: below its highest (the release has begun); 0: the release too
    release_drop_bar: float = 0.0


@dataclass(frozen=True, slots=True)
class FilterParams:
    """Recursive filter of ch. 8: p_est += kd (p_obs - p_est), or its variance-aware forms.

    ``fixed`` is the thesis's filter with gain kd; ``variance`` weighs each
    observation by its uncertainty (a Kalman filter of a slowly drifting constant);
    ``change`` averages while the brake is steady and tracks when a sequential test
    finds it changing (:mod:`apest.core.change_filter`).
    """

    kind: Literal["fixed", "variance", "change"] = "fixed"
    initial_bar: float = 0.4
    kd: float = 0.2
    initial_spread_bar: float = 0.1
    process_noise_bar: float = 0.002  # drift of the true value per event (1 sigma)
    #: ``change``: the evidence (nats) for a changing brake that switches to tracking,
    #: and for a steady one that switches back to averaging
    change_threshold: float = 6.0
    steady_threshold: float = 3.0
    gate_sigma: float = 4.0  # innovations beyond this many sigmas are outliers
    min_observation_std_bar: float = 0.005
    min_valid_observations: int = 5
    plausible_min_bar: float = 0.05
    plausible_max_bar: float = 1.5
    fault_after: int = 3


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Everything the core needs: sample period, wheels, and each stage's parameters."""

    dt: float = 0.01
    stale_after_s: float = 0.1
    wheels: tuple[WheelSpec, ...] = DEFAULT_WHEELS
    derivative: DerivativeParams = field(default_factory=DerivativeParams)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    weco: WecoParams = field(default_factory=WecoParams)
    detector: DetectorParams = field(default_factory=DetectorParams)
    event: EventParams = field(default_factory=EventParams)
    filter: FilterParams = field(default_factory=FilterParams)
    onset: OnsetParams = field(default_factory=OnsetParams)
