"""The python-can internals the daemon relies on, in one place.

The daemon reads a socketcan bus's kernel socket itself (:meth:`apest.daemon.bus.
BusLink.receive`: python-can's ``recv(0)`` cost 5 times as much a frame in the
guest, docs/performance.md). That needs three things python-can does not promise:

- ``SocketcanBus.socket``, the bus's bound ``AF_CAN`` raw socket;
- ``SocketcanBus._is_filtered``, true when the kernel applies the bus's
  ``can_filters`` (then every frame the socket holds is one ``recv`` would return);
- ``can.interfaces.socketcan.socketcan.dissect_can_frame``, which splits a
  ``struct can_frame``/``canfd_frame`` into id, DLC, FD flags and data. apest calls
  python-can's own function, so a frame's length, and the DLC of a classic frame
  whose ``len8_dlc`` says 9 to 15 with 8 data bytes, are exactly what python-can
  puts in its ``Message``.

Written against python-can :data:`WRITTEN_FOR` (the version uv.lock holds).
Nothing else in apest touches python-can's private parts: tests/test_bus_adapter.py
holds each of the above to the installed python-can (the names, the signature, the
attributes on a real bus, the frames python-can's own ``capture_message`` returns),
so a release that changes them fails there, loudly, rather than in a vehicle.
"""

from __future__ import annotations

import socket
import sys
from typing import Any

#: the python-can release this adapter was written and tested against
WRITTEN_FOR = "4.6.1"

#: python-can's module that defines ``SocketcanBus`` and ``dissect_can_frame``
SOCKETCAN_MODULE = "can.interfaces.socketcan.socketcan"


def kernel_socket(bus: Any) -> socket.socket | None:
    """The kernel socket of a python-can ``SocketcanBus`` whose filters the kernel
    applies, else None (any other bus, or filters python-can applies in Python).

    Looked up in ``sys.modules``: a bus of that class exists only once python-can
    has imported the module, so other buses cost no import.
    """
    module = sys.modules.get(SOCKETCAN_MODULE)
    if module is None or not isinstance(bus, module.SocketcanBus):
        return None
    if getattr(bus, "_is_filtered", False) is not True:
        return None
    sock = getattr(bus, "socket", None)
    return sock if isinstance(sock, socket.socket) else None


def frame_dissector() -> Any:
    """python-can's ``dissect_can_frame(frame: bytes) -> (can_id, dlc, flags, data)``:
    ``can_id`` with the EFF/RTR/ERR flag bits, ``dlc`` as python-can's ``Message.dlc``
    (``len8_dlc`` included), ``flags`` the CAN FD flags (0 on a classic frame) and
    ``data`` the payload. Imports python-can's socketcan module."""
    import importlib

    return importlib.import_module(SOCKETCAN_MODULE).dissect_can_frame
