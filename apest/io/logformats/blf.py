"""Vector BLF logs, read with python-can's :class:`can.BLFReader`.

BLF is binary: zlib-compressed containers of objects, read one container at a
time (constant memory). Each CAN object python-can reports counts as one
record, numbered from 1 in :attr:`BadLine.lineno`; object types python-can does
not know (LIN, markers, ...) are skipped by it and not counted. Channels are
Vector's 1-based numbers, as in ASC files. A damaged file ends with one
:class:`BadLine` saying where.

>>> import tempfile, pathlib, can
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.blf"
>>> with can.BLFWriter(p) as w:
...     w.on_message_received(can.Message(timestamp=1.7e9, arbitration_id=0x123,
...                                       is_extended_id=False, data=b"\\x07", channel=0))
>>> [(f.channel, f.can_id, f.data) for f in read(p)]
[('1', 291, b'\\x07')]
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from apest.io.frames import Frame
from apest.io.logformats.records import BadLine, bad
from apest.io.logformats.resilient import channel_number, from_message
from apest.io.logformats.textio import compression, open_binary


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad records of a BLF file (plain or compressed)."""
    import can  # heavy: imported only when a BLF file is read

    recno = 0
    with open_binary(path) as fh:
        try:
            reader = can.BLFReader(fh)
            for msg in reader:
                recno += 1
                item = from_message(recno, "", msg, channel_number(msg.channel))
                if type(item) is BadLine:  # the record's text, only where it is shown
                    item = item._replace(text=f"{msg.arbitration_id:#x} {bytes(msg.data).hex()}")
                yield item
        except Exception as exc:  # python-can's parser raises many kinds on damaged files
            yield bad(recno + 1, "", f"damaged BLF file after {recno} records: {exc!r}")
            return
    size = path.stat().st_size
    if not compression(path) and size < reader.file_size:
        # python-can stops quietly at a cut-off container; the header knows the real size
        yield bad(recno + 1, "", f"truncated BLF file: {size} of {reader.file_size} bytes")
