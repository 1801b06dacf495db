"""Receive cost per frame on a real socketcan (run in the VM by ``daemon_load.py --vm``).

Sends batches of 100 frames on ``vcan0`` from a raw socket, and reads each batch
back on another socket two ways, interleaved, median of 5 rounds: python-can's
``SocketcanBus.recv(0)`` until empty (what :meth:`apest.daemon.bus.BusLink.receive`
does), and the same socket read directly with ``recvmsg(..., MSG_DONTWAIT)`` and
the id and data taken from the frame with ``struct`` (no ``can.Message``). Prints
one JSON line: microseconds per frame for each and their ratio.

    python bench/_vm_recv.py [channel]
"""

from __future__ import annotations

import json
import socket
import statistics
import struct
import sys
import time
from collections.abc import Callable

import can

FRAME = struct.Struct("=IB3x8s")
BATCH = 100
ROUNDS = 5


def _send_batch(tx: socket.socket) -> None:
    for i in range(BATCH):
        tx.send(FRAME.pack(0x123, 8, bytes([i & 0xFF] * 8)))  # 11-bit: not an input


def _drain_python_can(bus: can.BusABC) -> int:
    n = 0
    while bus.recv(0) is not None:
        n += 1
    return n


def _drain_raw(sock: socket.socket) -> int:
    n = 0
    unpack = FRAME.unpack_from
    while True:
        try:
            cf, _anc, _flags, _addr = sock.recvmsg(72, 64, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return n
        can_id, dlc, data = unpack(cf)
        _ = (can_id & 0x1FFFFFFF, data[:dlc])
        n += 1


def main() -> int:
    channel = sys.argv[1] if len(sys.argv) > 1 else "vcan0"
    tx = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    tx.bind((channel,))
    bus = can.Bus(interface="socketcan", channel=channel, fd=True)
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    per: dict[str, list[float]] = {"python_can_recv": [], "raw_recvmsg": []}
    drains: list[tuple[str, Callable[[], int]]] = [
        ("python_can_recv", lambda: _drain_python_can(bus)),
        ("raw_recvmsg", lambda: _drain_raw(sock)),
    ]
    for _ in range(ROUNDS):
        for name, drain in drains:
            _send_batch(tx)
            time.sleep(0.05)
            t0 = time.perf_counter()
            n = drain()
            dt = time.perf_counter() - t0
            per[name].append(1e6 * dt / max(1, n))
    bus.shutdown()
    tx.close()
    med = {k: round(statistics.median(v), 2) for k, v in per.items()}
    ratio = round(med["python_can_recv"] / med["raw_recvmsg"], 2)
    print(json.dumps({"us_per_frame": med, "ratio": ratio, "rounds": per}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
