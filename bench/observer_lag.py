"""Lag and noise of the acceleration observer against the causal h = 50 difference.

A synthetic wheel speed at 100 Hz: constant deceleration ``--a0`` for ``--pre`` s,
then a jerk-limited onset (a linear ramp of the acceleration by ``--delta`` m/s^2
over ``--ramp`` s, a brake biting), then constant; white noise ``--noise`` km/h and
the frame's 1/256 km/h rounding. Each method sees exactly the same samples.

Figures, per method (all times are *wall-clock*: when the output is produced):

- noise: std of the acceleration over the steady part (after a 5 s start-up),
  from the noisy, quantised speed;
- 3 sigma delay: time from the true onset until the *mean* response (the
  noise-free speed through the same filter, which is the average over noise
  realisations of a linear filter) has moved by 3 x its own noise std; the median
  of the first 3 sigma crossing over ``--runs`` noisy realisations is printed too;
- rise 10-90 %: of the mean response, between 10 % and 90 % of ``--delta``;
- ramp lag: the delay of the mean response behind a long ramp of the
  acceleration (the low-frequency group delay), measured at the end of a 4 s ramp.

A second table feeds each output, standardised against the last 10 s before the
onset, to the lower CUSUM (k = 0.5, calibrated for ARL0 = ``--arl0`` samples with
the variance factor measured on those 10 s), started 1 s before the onset as an
event would start it; it gives the median alarm delay and the median error of the
change-time estimate (``change_index``), both against the label of the sample,
and the runs that alarmed before the onset.

The eq. 36 difference labels its output with sample k - h; wheel.py pairs it with
the pressure of that sample. The "vs label" column subtracts that 0.5 s (for the
observer the label is the current sample, so it equals the wall-clock delay).

    .venv/bin/python bench/observer_lag.py [--sweep]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from apest.core.cusum import LowerCusum, variance_factor
from apest.core.derivative import SymmetricDifference
from apest.core.observer import AccelerationObserver

DT = 0.01


def acceleration_profile(n: int, i0: int, a0: float, delta: float, ramp_s: float) -> np.ndarray:
    t = (np.arange(n) - i0) * DT
    frac = np.clip(t / ramp_s, 0.0, 1.0) if ramp_s > 0 else (t >= 0).astype(float)
    return a0 - delta * frac


def speed_kmh(acc: np.ndarray, v0_kmh: float) -> np.ndarray:
    # exact integral of the piecewise-linear acceleration (trapezoid is exact for it)
    v = np.empty_like(acc)
    v[0] = v0_kmh / 3.6
    v[1:] = v0_kmh / 3.6 + np.cumsum(0.5 * (acc[1:] + acc[:-1]) * DT)
    return v * 3.6


def run(method: str, q: float, v: np.ndarray) -> tuple[np.ndarray, float]:
    """Return the output of each sample (NaN before the first) and its label shift (s)."""
    t = np.arange(len(v)) * DT
    out = np.full(len(v), np.nan)
    vl, tl = v.tolist(), t.tolist()
    if method == "diff":
        d = SymmetricDifference(h=50, dt=DT)
        for k in range(len(vl)):
            a = d.update(vl[k], tl[k])
            if a is not None:
                out[k] = a
        return out, 50 * DT
    obs = AccelerationObserver(dt=DT, jerk_psd=q)
    for k in range(len(vl)):
        out[k] = obs.update(vl[k], tl[k])
    return out, 0.0


def cusum_on(out: np.ndarray, i0: int, shift: float, arl0: float) -> tuple[float, float, bool]:
    """Alarm delay and change-time error (s, against the label), and a false alarm."""
    pre = out[i0 - int(10.0 / DT) : i0]
    mean, sd = float(np.mean(pre)), float(np.std(pre))
    zs = ((out - mean) / sd).tolist()
    vf = variance_factor(zs[i0 - int(10.0 / DT) : i0], 200)
    c = LowerCusum(k=0.5, arl0=arl0, variance_factor=vf)
    start = i0 - int(1.0 / DT)
    for i in range(start, len(zs)):
        if c.update(zs[i]):
            break
    if c.alarm_index is None or c.change_index is None:
        return float("nan"), float("nan"), False
    alarm, change = start + c.alarm_index, start + c.change_index
    return (alarm - i0) * DT - shift, (change - i0) * DT - shift, alarm < i0


def measure(method: str, q: float, args: argparse.Namespace, rng: np.random.Generator) -> dict:
    i0 = int(args.pre / DT)
    n = i0 + int((args.ramp + 3.0) / DT)
    acc = acceleration_profile(n, i0, args.a0, args.delta, args.ramp)
    clean = speed_kmh(acc, args.v0)
    mean_resp, shift = run(method, q, clean)
    steady = slice(int(5.0 / DT), i0)
    crossings, stds, alarms, changes, false = [], [], [], [], 0
    for _ in range(args.runs):
        noisy = np.round((clean + rng.normal(0.0, args.noise, n)) * 256.0) / 256.0
        out, _ = run(method, q, noisy)
        sd = float(np.std(out[steady] - mean_resp[steady]))
        stds.append(sd)
        below = np.nonzero(out[i0:] < args.a0 - 3.0 * sd)[0]
        crossings.append(below[0] * DT if len(below) else float("nan"))
        alarm, change, fa = cusum_on(out, i0, shift, args.arl0)
        alarms.append(alarm)
        changes.append(change)
        false += fa
    sd = statistics.fmean(stds)
    post = mean_resp[i0:] - args.a0
    moved = np.nonzero(post < -3.0 * sd)[0]
    d3 = moved[0] * DT if len(moved) else float("nan")
    t10 = np.nonzero(post < -0.1 * args.delta)[0][0] * DT
    t90 = np.nonzero(post < -0.9 * args.delta)[0][0] * DT
    # ramp lag: a 4 s ramp of the same jerk, read at its end
    jerk = args.delta / args.ramp if args.ramp > 0 else 1.0
    ramp_n = i0 + int(4.0 / DT)
    acc_r = args.a0 - jerk * np.clip((np.arange(ramp_n + 1) - i0) * DT, 0.0, None)
    resp_r, _ = run(method, q, speed_kmh(acc_r, args.v0))
    lag = (args.a0 - resp_r[ramp_n]) / jerk
    lag = 4.0 - lag  # wall-clock seconds the output trails the truth
    return {
        "noise": sd,
        "d3": d3,
        "d3_label": d3 - shift,
        "d3_noisy": statistics.median(crossings),
        "rise": t90 - t10,
        "lag": lag,
        "alarm": statistics.median(alarms),
        "change": statistics.median(changes),
        "false": false,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--v0", type=float, default=60.0, help="initial speed, km/h")
    ap.add_argument("--a0", type=float, default=-0.3, help="pre-braking acceleration, m/s^2")
    ap.add_argument("--delta", type=float, default=0.5, help="brake deceleration, m/s^2")
    ap.add_argument("--ramp", type=float, default=0.3, help="onset ramp duration, s")
    ap.add_argument("--pre", type=float, default=30.0, help="steady part, s")
    ap.add_argument("--noise", type=float, default=0.03, help="speed noise std, km/h")
    ap.add_argument("--runs", type=int, default=20, help="noisy realisations")
    ap.add_argument("--seed", type=int, default=6)
    ap.add_argument("--arl0", type=float, default=6000.0, help="CUSUM ARL0, samples")
    ap.add_argument("--sweep", action="store_true", help="also sweep the jerk PSD")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    default_q = AccelerationObserver().jerk_psd
    methods: list[tuple[str, str, float]] = [("eq. 36, h = 50 (causal)", "diff", 0.0)]
    qs = [0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0] if args.sweep else []
    for q in sorted({default_q, *qs}):
        tag = " (default)" if q == default_q else ""
        methods.append((f"observer, q = {q:g}{tag}", "obs", q))
    print(
        f"a0 = {args.a0} m/s^2, onset {args.delta} m/s^2 over {args.ramp} s, "
        f"noise {args.noise} km/h + 1/256 km/h rounding, 100 Hz, {args.runs} runs"
    )
    print(
        "| method | noise std m/s^2 | 3 sigma delay s | vs label s | noisy 1st crossing s "
        "| rise 10-90 % s | ramp lag s | closed-form lag s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for name, method, q in methods:
        m = measure(method, q, args, rng)
        rows.append((name, m))
        cf = 0.5 if method == "diff" else AccelerationObserver(jerk_psd=q).lag
        print(
            f"| {name} | {m['noise']:.4f} | {m['d3']:.2f} | {m['d3_label']:+.2f} "
            f"| {m['d3_noisy']:.2f} | {m['rise']:.2f} | {m['lag']:.3f} | {cf:.3f} |"
        )
    print()
    print(f"lower CUSUM, k = 0.5, ARL0 = {args.arl0:g} samples, from 1 s before the onset")
    print("| method | alarm delay vs label s | change estimate error s | alarms before onset |")
    print("|---|---|---|---|")
    for name, m in rows:
        print(f"| {name} | {m['alarm']:+.2f} | {m['change']:+.2f} | {m['false']}/{args.runs} |")


if __name__ == "__main__":
    main()
