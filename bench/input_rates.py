"""Wheel speeds at 20-100 Hz: held or interpolated onto the 100 Hz tick.

Each simulated drive (``apest simulate``, 100 Hz speeds) is replayed as it is and
with only every 2nd or 5th wheel-speed frame (50 Hz, 20 Hz), each with
``can.resample = "hold"`` and ``"linear"``; the reports are scored against the
truth (``apest.sim.score``). Prints one markdown table: mean absolute error of the
final estimates, accepted observations per run, and how far each variant's
estimates are from the same drive's at 100 Hz held.

    .venv/bin/python bench/input_rates.py [--scenarios all_wheels_flat,road_realistic]
        [--seeds 3] [--minutes 15] [--profiles default,thesis]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from _drive import CACHE, sim_log

from apest.config import parse_config
from apest.replay.bulk import fast_replay_log
from apest.sim.score import score_run

RATES = (100, 50, 20)


def decimated(src: Path, hz: int) -> Path:
    """``src`` with its wheel-speed frames thinned to ``hz`` (cached beside it)."""
    if hz == 100:
        return src
    every = 100 // hz
    dst = src.with_name(f"{src.stem}_speeds{hz}hz.log")
    if not dst.exists():
        out, n = [], 0
        for line in src.read_text().splitlines():
            if " 18FF100B#" in line:
                n += 1
                if (n - 1) % every:
                    continue
            out.append(line)
        tmp = dst.with_suffix(".tmp")
        tmp.write_text("\n".join(out) + "\n")
        tmp.rename(dst)
    return dst


def _moved(est: dict[str, float | None], ref: dict[str, float | None]) -> float:
    """The largest change of a wheel's estimate against the reference run."""
    diffs = [abs(e - r) for w, e in est.items() if e is not None and (r := ref[w]) is not None]
    return max(diffs, default=float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="all_wheels_flat,road_realistic")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--profiles", default="default,thesis")
    ap.add_argument("--cache", type=Path, default=CACHE)
    args = ap.parse_args()
    print("| scenario | profile | speeds | sampling | mean abs err bar | observations/run "
          "| max \\|estimate - 100 Hz held\\| bar |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for scenario in args.scenarios.split(","):
        for profile in args.profiles.split(","):
            rows: dict[tuple[int, str], list[tuple[float, int, float]]] = {}
            for seed in range(1, args.seeds + 1):
                log = sim_log(scenario, args.minutes, seed, args.cache)
                truth = json.loads(log.with_suffix(".truth.json").read_text())
                ref: dict[str, float | None] = {}
                for hz in RATES:
                    for sampling in ("hold", "linear"):
                        cfg = parse_config(
                            f'[estimator]\nprofile = "{profile}"\n[can]\nresample = "{sampling}"\n'
                        )
                        report = fast_replay_log(decimated(log, hz), cfg).report
                        score = score_run(truth, report)
                        errs = [
                            w.abs_error for w in score.wheels.values() if w.abs_error is not None
                        ]
                        est = {w: r["estimate_bar"] for w, r in report["wheels"].items()}
                        if hz == 100 and sampling == "hold":
                            ref = est
                        moved = _moved(est, ref)
                        obs = sum(len(r["observations"]) for r in report["wheels"].values())
                        rows.setdefault((hz, sampling), []).append(
                            (statistics.mean(errs) if errs else float("nan"), obs, moved)
                        )
            for (hz, sampling), runs in rows.items():
                err = statistics.mean(r[0] for r in runs)
                obs = statistics.mean(r[1] for r in runs)
                moved = max(r[2] for r in runs)
                print(f"| {scenario} | {profile} | {hz} Hz | {sampling} | {err:.4f} | {obs:.1f} "
                      f"| {moved:.4f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
