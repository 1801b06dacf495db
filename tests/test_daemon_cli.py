"""``apest run`` as a process: systemd notifications, SIGHUP, SIGTERM, exit codes."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def apest_run(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "apest", "run", *args],
        cwd=REPO,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def recv_until(sock: socket.socket, key: bytes, timeout: float = 60.0) -> list[bytes]:
    """Datagrams up to and including the first with ``key``; fail after a generous timeout."""
    got: list[bytes] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sock.settimeout(max(0.1, end - time.monotonic()))
        try:
            msg = sock.recv(4096)
        except TimeoutError:
            break
        got.append(msg)
        if key in msg.split(b"\n"):
            return got
    raise AssertionError(f"no {key!r} from apest; got {got}")


def json_lines(text: str) -> list[dict[str, object]]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


class Lines:
    """A process's stderr, read line by line on a thread, so a test can wait for an event."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            with self._cv:
                self.lines.append(line)
                self._cv.notify_all()

    def wait_for(self, event: str, timeout: float = 60.0) -> None:
        """Until a JSON line with this event has come (a generous timeout, not a timing)."""
        with self._cv:
            ok = self._cv.wait_for(
                lambda: any(f'"event": "{event}"' in x for x in self.lines), timeout
            )
        assert ok, f"no {event} from apest; got {self.lines[-5:]}"

    def text(self) -> str:
        self._thread.join(60)
        return "".join(self.lines)


def test_sigterm_saves_state_and_exits_0_with_notify(tmp_path: Path) -> None:
    name = f"apest-cli-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    conf = tmp_path / "apest.toml"
    conf.write_text("[output]\nestimate_rate_hz = 10\n")
    proc = apest_run(
        "--interface",
        "virtual",
        "--channel",
        name,
        "--config",
        str(conf),
        "--state-dir",
        str(tmp_path / "state"),
        env={"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "400000", "WATCHDOG_PID": ""},
    )
    lines = Lines(proc)
    try:
        ready = recv_until(sock, b"READY=1")
        # per wheel: state, estimate, count (no frames here, so the inputs are stale)
        assert any(m.startswith(b"READY=1\nSTATUS=FL stale 0.400 bar n=0; ") for m in ready), ready
        recv_until(sock, b"WATCHDOG=1")  # the tick loop pings
        recv_until(sock, b"WATCHDOG=1")
        proc.send_signal(signal.SIGUSR1)  # a health report now
        lines.wait_for("health")
        proc.send_signal(signal.SIGHUP)  # reload the (unchanged) file
        lines.wait_for("config_reloaded")
        proc.send_signal(signal.SIGTERM)
        stopping = recv_until(sock, b"STOPPING=1")
        proc.wait(timeout=60)
        err = lines.text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
    assert proc.returncode == 0, err
    assert stopping
    events = json_lines(err)  # not a terminal: JSON lines
    names = [e["event"] for e in events]
    assert names[:2] == ["state_absent", "started"]
    assert "config_reloaded" in names
    (health,) = [e for e in events if e["event"] == "health"]
    assert health["ticks"] > 0 and health["tick_ms_p99"] >= health["tick_ms_p50"] > 0
    # no frames: the core never ticked (it ticks on wheel-speed frames), the loop did
    assert health["frames"]["received"] == 0 and health["core_ticks"] == 0
    assert names[-2:] == ["stopping", "state_saved"]
    assert events[-2]["reason"] == "SIGTERM"
    doc = json.loads((tmp_path / "state" / "state.json").read_text())
    assert set(doc["wheels"]) == {"FL", "FR", "RL", "RR"}


def test_sigint_also_stops_cleanly(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")  # a socket path this time, not abstract
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    state = tmp_path / "state"
    proc = apest_run(
        "--interface",
        "virtual",
        "--channel",
        uuid.uuid4().hex,
        "--state-dir",
        str(state),
        env={"NOTIFY_SOCKET": path},
    )
    try:
        recv_until(sock, b"READY=1")
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
    assert proc.returncode == 0, err
    assert (state / "state.json").is_file()
    assert json_lines(err)[-2]["reason"] == "SIGINT"


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ('[inputs]\nroad_slope = "APEST_EstimateFL.ApplicationPressure"\n', "0x18FF2080"),
        ("[estimator.filter]\nkd = 7\n", "estimator.filter.kd"),
    ],
)
def test_bad_config_is_one_line_and_exit_2(tmp_path: Path, config: str, message: str) -> None:
    conf = tmp_path / "bad.toml"
    conf.write_text(config)
    proc = apest_run("--interface", "virtual", "--config", str(conf), "--state-dir", str(tmp_path))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("apest run: ") and message in lines[0]


def test_unknown_interface_is_exit_2(tmp_path: Path) -> None:
    proc = apest_run("--interface", "nonsense", "--state-dir", str(tmp_path))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "--interface nonsense" in err
