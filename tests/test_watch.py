"""``apest watch`` on python-can's virtual interface: a sender thread publishes apest's
frames (encoded by apest's own :class:`~apest.io.codec.OutputEncoder`), and the watch
shows them decoded, as lines when stdout is not a terminal and as a view updated in
place when it is; Ctrl-C stops it quietly.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from apest.cli import main
from apest.cli.watch import LiveView
from apest.config import load_config, parse_config
from apest.io.codec import OutputEncoder
from apest.io.published import Estimate, PublishedDecoder, Status


def estimate_values(k: int) -> dict[str, float | None]:
    return {
        "ApplicationPressure": 0.4 + 0.01 * k,
        "LastObservedPressure": None if k == 0 else 0.412,
        "ObservationCount": k,
        "EstimateSpread": 0.15 if k < 2 else 0.008,
        "EstimateState": 1 if k < 2 else 2,
    }


STATUS = {
    "Uptime": 0.0,
    "TickOverruns": 0,
    "DecodeErrors": 3,
    "StaleInputs": 4,
    "MissingInputs": 0,
    "BusErrors": 1,
    "FitErrors": 0,
}


def sender(channel: str, config_text: str = "", rounds: int = 4) -> Callable[[], None]:
    """A thread body that publishes ``rounds`` rounds of apest's frames on ``channel``."""
    cfg = parse_config(config_text)
    enc = OutputEncoder(cfg, list(cfg.wheels))

    def run() -> None:
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            time.sleep(0.5)  # the watch opens its bus first
            for k in range(rounds):
                for w in cfg.wheels:
                    i, d = enc.estimate(w, estimate_values(k))
                    bus.send(can.Message(arbitration_id=i, data=d, is_extended_id=True))
                i, d = enc.status_frame(STATUS | {"Uptime": float(k)})
                bus.send(can.Message(arbitration_id=i, data=d, is_extended_id=True))
                bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
                time.sleep(0.05)
        finally:
            bus.shutdown()

    return run


def watch(channel: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    t = threading.Thread(target=sender(channel))
    t.start()
    args = ["watch", "--interface", "virtual", "--channel", channel, "--duration", "2"]
    try:
        code = main(args)
    finally:
        t.join()
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_lines_when_stdout_is_not_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = watch("watch-lines", capsys)
    assert code == 0 and err == ""
    lines = [line.split(" ", 1)[1] for line in out.splitlines()]  # without the clock
    fl = [x for x in lines if x.startswith("FL ")]
    assert fl == [
        "FL learning: estimate 0.400 bar, last observation none yet, 0 observations, "
        "spread 0.150 bar",
        "FL learning: estimate 0.410 bar, last observation 0.412 bar, 1 observations, "
        "spread 0.150 bar",
        "FL valid: estimate 0.420 bar, last observation 0.412 bar, 2 observations, "
        "spread 0.008 bar",
        "FL valid: estimate 0.430 bar, last observation 0.412 bar, 3 observations, "
        "spread 0.008 bar",
    ]
    # the status changes only by its uptime: one line
    assert [x for x in lines if x.startswith("status")] == [
        "status: up 0 s, tick overruns 0, decode errors 3, bus errors 1, fit errors 0; "
        "stale: driver; missing: none"
    ]
    assert len(lines) == 4 * 4 + 1


def test_another_source_address_needs_its_config(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """A vehicle whose apest publishes from source address 0x90: the default layout's
    watch sees nothing (exit 1), the vehicle's configuration sees every frame."""
    text = "[can]\noutput_source_address = 0x90\n"
    t = threading.Thread(target=sender("watch-sa", text))
    t.start()
    try:
        code = main(
            ["watch", "--interface", "virtual", "--channel", "watch-sa", "--duration", "1.5"]
        )
    finally:
        t.join()
    cap = capsys.readouterr()
    assert code == 1 and cap.out == ""
    assert cap.err.splitlines() == [
        "apest watch: no frame of apest's on virtual watch-sa in 1.5 s (ids 0x18FF2080, "
        "0x18FF2180, 0x18FF2280, 0x18FF2380, 0x18FF2F80)"
    ]
    cfg = tmp_path / "sa.toml"
    cfg.write_text(text)
    t = threading.Thread(target=sender("watch-sa2", text))
    t.start()
    try:
        args = ["watch", "--interface", "virtual", "--channel", "watch-sa2", "--duration", "2"]
        code = main([*args, "--config", str(cfg)])
    finally:
        t.join()
    out = capsys.readouterr().out
    assert code == 0 and out.count(" FL ") == 4 and out.count(" status: ") == 1


def test_the_live_view_is_redrawn_in_place() -> None:
    out = io.StringIO()
    view = LiveView(out, ["FL", "FR"], "virtual x", [0x18FF2080, 0x18FF2F80])
    view.refresh(100.0)
    first = out.getvalue()
    assert first.startswith("\x1b[J") and "waiting for apest's frames" in first
    drawn = first.count("\n")
    view.update(Estimate("FL", 0.401, 0.398, 23, 0.008, "valid"), 0.0)
    view.update(Status(12, 0, 2, 0, 0, ("wheel speeds",), ()), 0.0)
    view.refresh(100.1)  # too soon: nothing drawn
    assert out.getvalue() == first
    view.refresh(100.5)
    second = out.getvalue()[len(first) :]
    assert second.startswith(f"\x1b[{drawn}F\x1b[J")  # back to the top, cleared, redrawn
    text = second.split("\x1b[J", 1)[1].splitlines()
    assert text[2].split() == ["wheel", "state", "estimate", "bar", "last", "obs.", "bar",
                               "observations", "spread", "bar"]  # fmt: skip
    assert text[4].split() == ["FL", "valid", "0.401", "0.398", "23", "0.008"]
    assert text[5].split() == ["FR", "-", "-", "-", "-", "-"]
    assert "stale: wheel speeds; missing: none" in second
    assert second.count("\n") == drawn + 1  # one more line: the status has two


def test_a_decoder_reads_back_what_the_encoder_wrote() -> None:
    cfg = load_config()
    enc, dec = OutputEncoder(cfg, list(cfg.wheels)), PublishedDecoder(cfg)
    for k in range(3):
        i, d = enc.estimate("RL", estimate_values(k))
        v = estimate_values(k)
        assert dec.decode(i, d) == Estimate(
            "RL",
            round(float(v["ApplicationPressure"] or 0), 3),
            v["LastObservedPressure"],
            k,
            float(v["EstimateSpread"] or 0),
            "learning" if k < 2 else "valid",
        )
    i, d = enc.status_frame(STATUS | {"MissingInputs": 3})
    assert dec.decode(i, d) == Status(
        0, 0, 3, 1, 0, ("driver",), ("wheel speeds", "brake pressures")
    )
    assert dec.decode((i & 0x03FFFFFF) | (3 << 26), d) is not None  # any priority
    assert dec.decode(i, d[:4]) is None and dec.decode(0x18FF100B, d) is None


def test_ctrl_c_stops_it_quietly(tmp_path: Path) -> None:
    """On a terminal (a pseudo-terminal here), once the view says it is waiting: Ctrl-C
    ends it with exit 0 and nothing on stderr."""
    import pty
    import select

    from ctrl_c import default_sigint

    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "apest", "watch", "--interface", "virtual", "--channel", "x"],
        stdout=slave,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
        env=dict(os.environ),
        preexec_fn=default_sigint,  # as a terminal's foreground job has it
    )
    os.close(slave)
    seen = b""
    deadline = time.monotonic() + 120  # a loaded machine imports slowly
    # The pseudo-terminal hands the screen over in pieces: wait for its last line too.
    while b"waiting for apest's frames" not in seen or b"Ctrl-C stops" not in seen:
        assert time.monotonic() < deadline and proc.poll() is None, seen
        if select.select([master], [], [], 0.5)[0]:
            seen += os.read(master, 4096)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    os.close(master)
    assert proc.returncode == 0, err
    assert err == b""
