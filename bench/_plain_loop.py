"""The plain loop a user writes to read a CAN log: python-can's LogReader, cantools' decode.

    python bench/_plain_loop.py LOG DBC [DBC ...]

Every frame of the log is read by ``can.LogReader`` and, if a DBC knows its id,
decoded by its message's ``decode`` (a frame cantools cannot decode is counted;
non-strict loading, so real DBCs' quirks load; an
11-bit and a 29-bit id of one number are two messages, as on the bus). Prints the
number of frames. This is the baseline ``bench/replay_speed.py --whole-process``
times ``apest replay`` against: the whole process, start-up included.
"""

from __future__ import annotations

import sys

import can
import cantools


def main(argv: list[str]) -> int:
    log, dbcs = argv[0], argv[1:]
    db = cantools.database.Database(strict=False)
    for path in dbcs:
        db.add_dbc_file(path)
    known = {(m.frame_id, m.is_extended_frame): m for m in db.messages}
    frames = errors = 0
    for msg in can.LogReader(log):
        frames += 1
        m = known.get((msg.arbitration_id, msg.is_extended_id))
        if m is not None and len(msg.data) >= m.length:
            try:
                m.decode(msg.data)
            except cantools.database.DecodeError:  # e.g. a multiplexer value it lacks
                errors += 1
    print(frames, errors)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
