"""Shared by the benchmarks: a simulated drive on foreign buses.

:func:`coach` re-encodes a log in apest's layout onto the coach's buses
(tests/foreign_layout.py: two DBCs, 11-bit ids, Motorola wheel speeds at 50 Hz,
multiplexed kPa pressures, value-table flags, unrelated traffic) and gives the
config that reads it; :func:`j1939` does the same for the J1939 preset
(tests/test_j1939.py's translation). bench/accuracy.py's foreign-layout row is
``coach(log, tmp)`` replayed and scored like the drive itself::

    flog, fcfg = coach(log, Path(tmp))
    out["scores"]["default, coach bus"] = score_run(truth, replay_log(flog, fcfg).report)
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "tests") not in sys.path:
    sys.path.insert(0, str(ROOT / "tests"))
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def coach(log: Path, out_dir: Path, *, resample: str = "hold") -> tuple[Path, Any]:
    """``log`` on the coach's buses (cached beside ``out_dir``'s name), and its config."""
    import foreign_layout

    from apest.config import parse_config

    dst = out_dir / f"{log.stem}_coach.log"
    if not dst.exists():
        tmp = dst.with_suffix(".tmp")
        foreign_layout.reencode(log, tmp)
        tmp.rename(dst)
    text = foreign_layout.config_text().replace("[can]", f'[can]\nresample = "{resample}"')
    return dst, parse_config(text, source="coach (tests/foreign_layout.py)")


def j1939(log: Path, out_dir: Path) -> tuple[Path, Any]:
    """``log`` as J1939 frames (HRW wheel speeds at 100 Hz, EBC1/CCVS1/ERC1 at 10 Hz)."""
    from test_j1939 import J1939_DBC, _to_j1939

    from apest.config import parse_config

    dst = out_dir / f"{log.stem}_j1939.log"
    if not dst.exists():
        tmp = dst.with_suffix(".tmp")
        _to_j1939(log, tmp)
        tmp.rename(dst)
    text = f'preset = "j1939"\n\n[can]\ndbc = "{J1939_DBC}"\n'
    return dst, parse_config(text, source="j1939 preset")


def coach_files(log: Path, out_dir: Path) -> tuple[Path, Path, list[str]]:
    """:func:`coach` as files for a command line: the log, its config, its DBCs."""
    import foreign_layout

    dst, _ = coach(log, out_dir, resample="auto")
    cfg = out_dir / "coach.toml"
    cfg.write_text(foreign_layout.config_text())
    return dst, cfg, [str(foreign_layout.CHASSIS), str(foreign_layout.POWERTRAIN)]


def j1939_files(log: Path, out_dir: Path) -> tuple[Path, Path, list[str]]:
    """:func:`j1939` as files for a command line: the log, its config, its DBC."""
    from test_j1939 import J1939_DBC

    dst, _ = j1939(log, out_dir)
    cfg = out_dir / "j1939.toml"
    cfg.write_text(f'preset = "j1939"\n\n[can]\ndbc = "{J1939_DBC}"\n')
    return dst, cfg, [str(J1939_DBC)]
