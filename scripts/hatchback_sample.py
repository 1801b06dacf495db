"""Write dbc/examples/hatchback.log: a few seconds of a simulated drive on the example
hatchback's bus (dbc/examples/hatchback.dbc, read with dbc/examples/hatchback.toml).

The drive is apest's simulator (``apest simulate``, all_wheels_flat, seed 1), re-encoded
onto the car's bus as tests/foreign_layout.py does it (``reencode_car``: m/s wheel speeds
at 50 Hz, FL's chamber pressure as the master-cylinder pressure in psi behind a
multiplexer, the car's own traffic beside it), cut to the seconds around its first
braking. Run from the checkout (an argument: write there instead):

    .venv/bin/python scripts/hatchback_sample.py [OUT]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the window kept, in seconds from the drive's start: the first braking and before it
WINDOW_S = (17.0, 22.5)


def main(argv: list[str]) -> int:
    sys.path.insert(0, str(ROOT / "tests"))
    import foreign_layout

    from apest.sim.loop import T0
    from apest.sim.output import write_outputs

    a, b = T0 + WINDOW_S[0], T0 + WINDOW_S[1]
    with tempfile.TemporaryDirectory() as tmp:
        drive, truth, car = (Path(tmp) / n for n in ("drive.log", "truth.json", "car.log"))
        write_outputs("all_wheels_flat", 1, drive, truth, WINDOW_S[1] + 1.0)
        foreign_layout.reencode_car(drive, car)
        lines = [x for x in car.read_text().splitlines() if a <= float(x[1 : x.index(")")]) < b]
    out = Path(argv[0]) if argv else ROOT / "dbc" / "examples" / "hatchback.log"
    out.write_text("\n".join(lines) + "\n", encoding="ascii")
    print(f"{len(lines)} frames, {b - a:g} s -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
