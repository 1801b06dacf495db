"""The selectable components are wired: observer, CUSUM, event fit, filter kind."""

from __future__ import annotations

from pathlib import Path

import pytest
import synthlog

from apest.config import parse_config
from apest.core.cusum import LowerCusum
from apest.core.estimator import Estimator
from apest.core.observer import AccelerationObserver
from apest.core.recursive_filter import RecursiveFilter, VarianceAwareFilter
from apest.replay import replay_log

VARIANTS = {
    "observer": "[estimator]\nprofile = 'thesis'\n[estimator.derivative]\nmethod = 'observer'\n",
    "cusum": "[estimator]\nprofile = 'thesis'\n[estimator.detector]\nmethod = 'cusum'\n",
    "fit": "[estimator]\nprofile = 'thesis'\n[estimator.onset]\nmethod = 'fit'\n",
    "variance": "[estimator]\nprofile = 'thesis'\n[estimator.filter]\nkind = 'variance'\n",
}


def test_each_component_is_built_from_the_config() -> None:
    w = Estimator(parse_config(VARIANTS["observer"]).estimator).wheels[0]
    assert isinstance(w.deriv, AccelerationObserver) and w.pdelay.n == 0
    w = Estimator(parse_config(VARIANTS["cusum"]).estimator).wheels[0]
    assert isinstance(w.cusum, LowerCusum)
    w = Estimator(parse_config(VARIANTS["fit"]).estimator).wheels[0]
    assert w.pending == []
    w = Estimator(parse_config(VARIANTS["variance"]).estimator).wheels[0]
    assert isinstance(w.filter, VarianceAwareFilter)
    w = Estimator(parse_config("[estimator]\nprofile = 'thesis'\n").estimator).wheels[0]
    assert isinstance(w.filter, RecursiveFilter) and w.cusum is None and w.pending is None


@pytest.fixture(scope="module")
def single_wheel_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    path = tmp_path_factory.mktemp("comp") / "fl.log"
    # FL's truth (0.55 bar) is away from the initial constant (0.4): learning must move it
    app = {"FL": 0.55, "FR": 0.45, "RL": 0.35, "RR": 0.50}
    drive = synthlog.Drive(app_bar=app, braked=("FL",), noise_kmh=0.02, events=6, ramp_bar_s=0.8)
    return path, synthlog.write(path, drive)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_each_component_learns_from_a_drive(
    variant: str, single_wheel_log: tuple[Path, dict[str, object]]
) -> None:
    path, _truth = single_wheel_log
    fl = replay_log(path, parse_config(VARIANTS[variant])).report["wheels"]["FL"]
    assert len(fl["observations"]) >= 4, fl["rejected_events"]
    assert 0.0 < fl["estimate_bar"] < 1.2


def test_the_default_profile_beats_the_thesis(
    single_wheel_log: tuple[Path, dict[str, object]],
) -> None:
    """FL's true application pressure is 0.55 bar: the default profile (event fit and
    variance-aware filter) gets there in six events, the thesis reads low."""
    path, _truth = single_wheel_log
    thesis = replay_log(path, parse_config("[estimator]\nprofile = 'thesis'\n")).report
    fit = replay_log(path, parse_config("")).report
    err_thesis = abs(thesis["wheels"]["FL"]["estimate_bar"] - 0.55)
    err_fit = abs(fit["wheels"]["FL"]["estimate_bar"] - 0.55)
    # measured: 0.0078 bar (estimate 0.5578), as docs/accuracy.md's 0.003 - 0.012 on the
    # simulator; each of the six observations within 0.010 bar of the truth
    assert err_fit < 0.015, fit["wheels"]["FL"]
    for o in fit["wheels"]["FL"]["observations"]:
        assert abs(o["pressure_bar"] - 0.55) < 0.02, o
    # measured: 0.299 bar low (it reads the pressure 0.5 s before the onset)
    assert err_thesis > 0.2
