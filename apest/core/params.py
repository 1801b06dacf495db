"""Parameters of the estimator core: plain frozen data, no I/O.

:mod:`apest.config` builds these from the TOML file; the core only ever sees them.
Each field's meaning and default is documented in ``docs/configuration.md``.

Each class checks its own fields in ``validate()``, beside their definitions, so
that a range and the field it bounds are read (and changed) together. A bad value
raises :class:`ParamError` naming the field as the class knows it; a class that
holds others prefixes their field names with its own (``onset.pre_s``), and
:mod:`apest.config` prefixes the TOML section (``estimator.``).

>>> FilterParams(kd=1.5).validate()
Traceback (most recent call last):
...
apest.core.params.ParamError: kd = 1.5: must be in (0, 1]
>>> EstimatorParams(onset=OnsetParams(sweeps=0)).validate()
Traceback (most recent call last):
...
apest.core.params.ParamError: onset.sweeps = 0: must be >= 1
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Side = Literal["left", "right"]


class ParamError(ValueError):
    """A parameter outside its range: ``field`` (dotted below the class that checked
    it), the offending ``value`` and ``why`` it is wrong (what it must be)."""

    def __init__(self, field: str, value: object, why: str) -> None:
        super().__init__(f"{field} = {value!r}: {why}")
        self.field = field
        self.value = value
        self.why = why

    def within(self, name: str) -> ParamError:
        """The same error as seen by the holder of the checked object: ``name.field``."""
        return ParamError(f"{name}.{self.field}", self.value, self.why)


def require(ok: bool, field: str, value: object, why: str) -> None:
    """Raise :class:`ParamError` unless ``ok``."""
    if not ok:
        raise ParamError(field, value, why)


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

    def validate(self) -> None:
        require(1 <= self.h <= 1000, "h", self.h, "must be between 1 and 1000")
        require(self.jerk_psd > 0, "jerk_psd", self.jerk_psd, "must be > 0")
        require(self.speed_noise_kmh >= 0, "speed_noise_kmh", self.speed_noise_kmh, "must be >= 0")
        require(
            self.observer_memory_s > 0, "observer_memory_s", self.observer_memory_s, "must be > 0"
        )


@dataclass(frozen=True, slots=True)
class ReferenceParams:
    """Pre-braking reference (ch. 7.3.3): rolling window and the minimum needed."""

    window: int = 200
    min_samples: int = 100
    # m/s^2: floor of the standard deviation, about the resolution of the h = 50
    # difference of 1/256 km/h speeds (0.0011 m/s^2), so that quantisation steps of
    # a noise-free signal do not look like deviations (and nothing divides by zero)
    min_std: float = 1e-3

    def validate(self) -> None:
        require(self.window >= 2, "window", self.window, "must be >= 2")
        require(
            1 <= self.min_samples <= self.window,
            "min_samples",
            self.min_samples,
            f"must be between 1 and the window ({self.window})",
        )
        require(self.min_std > 0, "min_std", self.min_std, "must be > 0")


@dataclass(frozen=True, slots=True)
class WecoParams:
    """Western Electric rules (ch. 5); the thesis's modified set is rules 1 and 3."""

    rules: tuple[int, ...] = (1, 3)
    side: Literal["both", "lower"] = "both"

    def validate(self) -> None:
        ok = all(rule in (1, 2, 3, 4) for rule in self.rules)
        require(ok, "rules", self.rules, "each rule must be 1, 2, 3 or 4")
        require(bool(self.rules), "rules", self.rules, "must name at least one rule")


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

    def validate(self) -> None:
        require(self.cusum_k >= 0, "cusum_k", self.cusum_k, "must be >= 0")
        require(self.cusum_arl0 > 1, "cusum_arl0", self.cusum_arl0, "must be > 1 sample")
        require(
            self.cusum_variance_factor > 0,
            "cusum_variance_factor",
            self.cusum_variance_factor,
            "must be > 0",
        )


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

    def validate(self) -> None:
        """The own fields; that ``require_clutch_open`` has a clutch signal to read is
        the configuration's concern (the inputs are not estimator parameters)."""
        require(
            self.pressure_threshold_bar >= 0,
            "pressure_threshold_bar",
            self.pressure_threshold_bar,
            "must be >= 0",
        )
        require(
            0 <= self.speed_min_kmh < self.speed_max_kmh,
            "speed_min_kmh",
            self.speed_min_kmh,
            f"must be >= 0 and below speed_max_kmh ({self.speed_max_kmh})",
        )
        require(
            self.turning_max_ratio > 0, "turning_max_ratio", self.turning_max_ratio, "must be > 0"
        )
        require(
            self.accelerator_max_pct >= 0,
            "accelerator_max_pct",
            self.accelerator_max_pct,
            "must be >= 0 (a negative limit would reject every event)",
        )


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

    def validate(self) -> None:
        require(self.pre_s > 0, "pre_s", self.pre_s, "must be > 0")
        require(
            0.2 <= self.p_hi_bar <= 10, "p_hi_bar", self.p_hi_bar, "must be between 0.2 and 10 bar"
        )
        require(
            1 <= self.downsample <= 50, "downsample", self.downsample, "must be between 1 and 50"
        )
        require(
            0 < self.fine_step_bar <= self.coarse_step_bar,
            "fine_step_bar",
            self.fine_step_bar,
            f"must be > 0 and <= coarse_step_bar ({self.coarse_step_bar})",
        )
        require(self.sweeps >= 1, "sweeps", self.sweeps, "must be >= 1")
        require(self.min_above_s >= 0, "min_above_s", self.min_above_s, "must be >= 0")
        require(self.min_evidence >= 0, "min_evidence", self.min_evidence, "must be >= 0")
        require(
            self.variance_inflation > 0,
            "variance_inflation",
            self.variance_inflation,
            "must be > 0",
        )
        require(self.body_weight >= 0, "body_weight", self.body_weight, "must be >= 0")
        require(
            0 <= self.cg_height_over_wheelbase < 1,
            "cg_height_over_wheelbase",
            self.cg_height_over_wheelbase,
            "must be >= 0 and < 1",
        )
        require(
            0.1 <= self.front_axle_share <= 0.9,
            "front_axle_share",
            self.front_axle_share,
            "must be between 0.1 and 0.9",
        )
        require(
            0 <= self.lag_probe_s <= 0.1,
            "lag_probe_s",
            self.lag_probe_s,
            "must be between 0 (lags not learned) and 0.1 s",
        )
        require(0 < self.lag_max_s <= 0.5, "lag_max_s", self.lag_max_s, "must be in (0, 0.5] s")
        require(self.lag_prior_s > 0, "lag_prior_s", self.lag_prior_s, "must be > 0")
        require(0 < self.lag_memory <= 1, "lag_memory", self.lag_memory, "must be in (0, 1]")
        require(
            0 <= self.lag_dead_zone_s < self.lag_max_s,
            "lag_dead_zone_s",
            self.lag_dead_zone_s,
            f"must be >= 0 and < lag_max_s ({self.lag_max_s})",
        )
        require(
            0 <= self.min_window_s <= 10,
            "min_window_s",
            self.min_window_s,
            "must be between 0 (the window ends at p_hi_bar) and 10 s",
        )
        require(
            self.buffer_s > self.pre_s,
            "buffer_s",
            self.buffer_s,
            f"must be longer than pre_s ({self.pre_s})",
        )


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

    def validate(self) -> None:
        require(0 < self.kd <= 1, "kd", self.kd, "must be in (0, 1]")
        require(
            0 <= self.initial_bar <= 10,
            "initial_bar",
            self.initial_bar,
            "must be between 0 and 10 bar",
        )
        require(
            self.initial_spread_bar > 0,
            "initial_spread_bar",
            self.initial_spread_bar,
            "must be > 0",
        )
        require(
            self.min_valid_observations >= 1,
            "min_valid_observations",
            self.min_valid_observations,
            "must be >= 1",
        )
        require(
            0 <= self.plausible_min_bar < self.plausible_max_bar,
            "plausible_min_bar",
            self.plausible_min_bar,
            f"must be >= 0 and below plausible_max_bar ({self.plausible_max_bar})",
        )
        require(self.fault_after >= 1, "fault_after", self.fault_after, "must be >= 1")
        require(
            self.process_noise_bar >= 0, "process_noise_bar", self.process_noise_bar, "must be >= 0"
        )
        require(self.gate_sigma > 0, "gate_sigma", self.gate_sigma, "must be > 0")
        for name, value in (
            ("change_threshold", self.change_threshold),
            ("steady_threshold", self.steady_threshold),
        ):
            require(0 < value <= 100, name, value, "must be in (0, 100] nats of evidence")
        require(
            self.min_observation_std_bar > 0,
            "min_observation_std_bar",
            self.min_observation_std_bar,
            "must be > 0",
        )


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

    def validate(self) -> None:
        """The own fields, then each stage's (``ParamError`` names ``stage.field``)."""
        require(0.001 <= self.dt <= 0.1, "dt", self.dt, "must be between 0.001 and 0.1 s")
        require(self.stale_after_s >= self.dt, "stale_after_s", self.stale_after_s, "must be >= dt")
        stages = (
            ("derivative", self.derivative.validate),
            ("detector", self.detector.validate),
            ("onset", self.onset.validate),
            ("reference", self.reference.validate),
            ("weco", self.weco.validate),
            ("event", self.event.validate),
            ("filter", self.filter.validate),
        )
        for name, validate in stages:
            try:
                validate()
            except ParamError as exc:
                raise exc.within(name) from None
