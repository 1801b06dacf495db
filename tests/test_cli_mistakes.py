"""Every command against the mistakes a new user makes, run as the user runs it.

Each case is a subprocess of ``python -m apest`` in one workspace made once for the
module: a small simulated drive, its truth and its report, links to the drive (a
symbolic and a hard one), empty, garbage and binary files, a directory of logs, a
few configurations. For every case the test asserts that no traceback is printed,
the exit code, exactly one line on stderr where the mistake deserves one (naming
what is wrong), and that every file of the workspace is unchanged afterwards (its
sha256 before and after), no new file is left behind but the ones the case makes,
and no temporary file either.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
import stat
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from apest.config import BUILTIN_DBC, DATA_DIR

REPO = Path(__file__).resolve().parents[1]
ROOT = os.geteuid() == 0


def apest(
    args: list[str], cwd: Path, stdin: bytes | None = None, timeout: float = 300
) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(
        [sys.executable, "-m", "apest", *args],
        cwd=cwd,
        input=stdin if stdin is not None else b"",
        capture_output=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def ws(tmp_path_factory: pytest.TempPathFactory) -> Path:
    w = tmp_path_factory.mktemp("mistakes")
    sim = ["simulate", "--scenario", "all_wheels_flat", "--seed", "1", "--duration", "25"]
    assert apest([*sim, "--out", "drive.log", "--truth", "truth.json"], w).returncode == 0
    assert apest(["replay", "drive.log", "--json", "report.json", "-q"], w).returncode == 0
    (w / "link.log").symlink_to("drive.log")
    os.link(w / "drive.log", w / "hard.log")
    (w / "report-link.png").symlink_to("report.json")
    (w / "empty.log").write_bytes(b"")
    (w / "garbage.log").write_text("".join(f"line {i}: not a frame\n" for i in range(50)))
    (w / "noise.bin").write_bytes(random.Random(4).randbytes(8192))
    lines = (w / "drive.log").read_text().splitlines(keepends=True)
    (w / "mixed.log").write_text("".join(lines[:100]) + "garbage here\n" + "".join(lines[100:300]))
    # one frame in ten kept (a writer that fell behind), and 10 s kept of 25 (a gap)
    (w / "sparse.log").write_text("".join(x for i, x in enumerate(lines) if i % 40 < 4))
    t0 = float(lines[0][1:18])
    (w / "gaps.log").write_text("".join(x for x in lines if not 5.0 < float(x[1:18]) - t0 < 20.0))
    (w / "afile").write_text("a file, not a directory\n")
    (w / "adir").mkdir()
    (w / "logs" / "v1").mkdir(parents=True)
    shutil.copy(w / "drive.log", w / "logs" / "v1" / "a.log")
    (w / "logs" / "v1" / "can.csv").write_text(
        "timestamp,arbitration_id,extended,remote,error,dlc,data\n"
        "1700000000.0,0x18FF100B,1,0,0,8,AAAAAAAAAAA=\n"
    )
    (w / "map.csv").write_text("path,vehicle\nlogs/v1,truck1\n")
    (w / "cfg.toml").write_text('[estimator]\nprofile = "thesis"\n')
    (w / "typo.toml").write_text('[estimator]\nprofle = "thesis"\n')
    shutil.copy(BUILTIN_DBC, w / "my.dbc")
    (w / "dbccfg.toml").write_text('[can]\ndbc = "my.dbc"\n')
    shutil.copy(DATA_DIR / "scenarios" / "single_wheel.toml", w / "sc.toml")
    (w / "list.json").write_text("[]\n")
    (w / "wheels3.json").write_text('{"wheels": 3}\n')
    if not ROOT:
        (w / "ro").mkdir()
        (w / "ro").chmod(0o555)
        (w / "readonly.json").write_text("{}\n")
        (w / "readonly.json").chmod(0o444)
    return w


def snapshot(w: Path) -> dict[str, str]:
    """Every entry of the workspace: a file's sha256, a link's target, a directory."""
    out = {}
    for p in sorted(w.rglob("*")):
        rel = str(p.relative_to(w))
        if p.is_symlink():
            out[rel] = "-> " + os.readlink(p)
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@dataclass(frozen=True)
class Case:
    """A mistake: the command line, the exit code, and words of the one line it gives."""

    id: str
    args: tuple[str, ...]
    code: int
    says: str = ""  # in the one line on stderr
    one_line: bool = True
    stdin: str | None = None  # a workspace file piped in, or "" for nothing
    makes: tuple[str, ...] = ()  # files the case writes (removed afterwards)


def c(id: str, line: str, code: int = 2, says: str = "", **kw: object) -> Case:
    return Case(id, tuple(line.split()), code, says, **kw)  # type: ignore[arg-type]


SIM = "simulate --scenario single_wheel --seed 1"
OUT = "--out x.log --truth t.json"
SC = "simulate --scenario sc.toml --seed 1"
CASES = [
    # -- replay: inputs
    c("replay-missing-log", "replay nope.log", says="no such log file: nope.log"),
    c("replay-log-is-a-dir", "replay adir", says="adir is a directory"),
    c("replay-log-is-proc", "replay /proc", says="/proc is a directory"),
    c("replay-empty-log", "replay empty.log", says="empty.log: empty"),
    c("replay-all-garbage", "replay garbage.log", says="all 50 unreadable"),
    c("replay-binary-noise", "replay noise.bin", says="read as candump"),
    c("replay-json-as-log", "replay truth.json", says="truth.json: no CAN frame"),
    c("replay-wrong-format", "replay drive.log --format asc", says="read as asc"),
    c("replay-wrong-format-trc", "replay drive.log --format trc", says="read as trc"),
    c("replay-unknown-format", "replay drive.log --format xyz", says="invalid choice: 'xyz'"),
    c("replay-bad-profile", "replay drive.log --profile fast", says="invalid choice: 'fast'"),
    c("replay-strict-bad-line", "replay mixed.log --strict -q", 1, "mixed.log:101:"),
    c("replay-config-missing", "replay drive.log --config nope.toml", says="nope.toml"),
    c("replay-config-is-log", "replay drive.log --config drive.log", says="not valid TOML"),
    c("replay-config-typo", "replay drive.log --config typo.toml", says="profile, reference"),
    c("replay-no-command", "", says="required: COMMAND"),
    c("replay-unknown-command", "replai drive.log", says="invalid choice: 'replai'"),
    # -- replay: outputs that are inputs
    c("out-log-is-log", "replay drive.log -q --out-log drive.log", says="is the log"),
    c("out-log-dot-spelling", "replay drive.log -q --out-log ./drive.log", says="is the log"),
    c(
        "out-log-parent-spelling",
        "replay drive.log -q --out-log adir/../drive.log",
        says="is the log",
    ),
    c("out-log-symlink", "replay drive.log -q --out-log link.log", says="is the log"),
    c("out-log-hardlink", "replay drive.log -q --out-log hard.log", says="is the log"),
    c("log-via-symlink-json-hard", "replay link.log -q --json hard.log", says="is the log"),
    c("json-is-log", "replay drive.log -q --json drive.log", says="is the log"),
    c(
        "json-is-config",
        "replay drive.log -q --config cfg.toml --json cfg.toml",
        says="configuration",
    ),
    c("json-is-dbc", "replay drive.log -q --config dbccfg.toml --json my.dbc", says="is the DBC"),
    c(
        "json-and-out-log-same",
        "replay drive.log -q --json e.log --out-log e.log",
        says="same file",
    ),
    c(
        "json-and-out-log-stdout",
        "replay drive.log -q --json - --out-log -",
        says="both go to stdout",
    ),
    # -- replay: outputs that cannot be written
    c("json-no-dir", "replay drive.log -q --json nodir/r.json", says="no such directory nodir"),
    c("out-log-no-dir", "replay drive.log -q --out-log nodir/e.log", says="no such directory"),
    c(
        "json-parent-is-file",
        "replay drive.log -q --json afile/r.json",
        says="afile is not a directory",
    ),
    c("json-is-a-dir", "replay drive.log -q --json adir", says="is a directory"),
    c("json-in-proc", "replay drive.log -q --json /proc/r.json", says="cannot write in /proc"),
    c("out-log-csv", "replay drive.log -q --out-log e.csv", says="must end in .log"),
    c("out-log-zip", "replay drive.log -q --out-log e.log.zip", says="must end in .log"),
    c("out-log-blf", "replay drive.log -q --out-log e.blf", says="candump -l log"),
    # -- replay: standard input
    c("stdin-garbage", "replay -", says="standard input: no CAN frame", stdin="garbage.log"),
    c("stdin-empty", "replay -", says="standard input: empty", stdin=""),
    c("stdin-asc", "replay - --format asc", says="standard input takes candump", stdin="drive.log"),
    # -- fleet
    c("fleet-out-is-log", "fleet logs/v1/a.log --out logs/v1/a.log", says="must end in .csv"),
    c("fleet-out-is-csv-log", "fleet logs/v1/can.csv --out logs/v1/can.csv", says="is the log"),
    c("fleet-out-among-logs", "fleet logs --out logs/v1/can.csv", says="among the logs"),
    c("fleet-out-xlsx", "fleet logs --out f.xlsx", says="must end in .csv or .parquet"),
    c("fleet-out-no-dir", "fleet logs --out nodir/f.csv", says="no such directory nodir"),
    c("fleet-out-in-proc", "fleet logs --out /proc/f.csv", says="cannot write in /proc"),
    c("fleet-plot-xyz", "fleet logs --out f.csv --plot f.xyz", says="must end in .png"),
    c("fleet-plot-no-dir", "fleet logs --out f.csv --plot nodir/f.png", says="no such directory"),
    c("fleet-out-is-mapping", "fleet logs --mapping map.csv --out map.csv", says="is the mapping"),
    c("fleet-out-is-dir", "fleet logs --out adir", says="must end in .csv"),
    c("fleet-plot-stdout", "fleet logs --out - --plot -", says="--plot -: this output cannot go"),
    c("fleet-jobs-zero", "fleet logs --out f.csv --jobs 0", says="--jobs must be >= 1"),
    c("fleet-config-typo", "fleet logs --out f.csv --config typo.toml", says="estimator.profle"),
    # -- simulate
    c("sim-out-equals-truth", f"{SIM} --out x.log --truth x.log", says="same file"),
    c("sim-out-truth-spellings", f"{SIM} --out x.log --truth ./adir/../x.log", says="same file"),
    c("sim-out-under-file", f"{SIM} --out afile/x.log --truth t.json", says="afile is not a dir"),
    c("sim-truth-is-dir", f"{SIM} --out x.log --truth adir", says="is a directory"),
    c("sim-out-no-dir", f"{SIM} --out nodir/x.log --truth t.json", says="no such directory"),
    c("sim-out-asc", f"{SIM} --out x.asc --truth t.json", says="candump -l log"),
    c("sim-truth-is-scenario", f"{SC} --out x.log --truth sc.toml", says="is the scenario"),
    c("sim-bad-start", f"{SIM} {OUT} --start yesterday", says="--start yesterday"),
    c("sim-start-too-far", f"{SIM} {OUT} --start 1e20", says="--start must be"),
    c("sim-duration-nan", f"{SIM} {OUT} --duration nan", says="--duration must be"),
    c("sim-duration-zero", f"{SIM} {OUT} --duration 0", says="--duration must be"),
    c("sim-unknown-scenario", f"simulate --scenario nope --seed 1 {OUT}", says="unknown scenario"),
    c("sim-negative-seed", f"simulate --scenario single_wheel --seed -1 {OUT}", says="--seed must"),
    # -- demo
    c("demo-out-in-proc", "demo --out /proc/demo --minutes 1", says="cannot create"),
    c("demo-out-is-file", "demo --out afile --minutes 1", says="is a file"),
    c("demo-minutes-zero", "demo --minutes 0", says="--minutes"),
    # -- report
    c("report-truth", "report truth.json", says="simulator's ground truth"),
    c("report-missing", "report nope.json", says="cannot read nope.json"),
    c("report-log", "report drive.log", says="is not JSON"),
    c("report-dir", "report adir", says="adir is a directory"),
    c("report-list", "report list.json", says="not a replay report"),
    c("report-wheels-not-table", "report wheels3.json", says="not a replay report"),
    c("report-plot-no-dir", "report report.json --plot nodir/x.png", says="no such directory"),
    c("report-plot-xyz", "report report.json --plot x.xyz", says="must end in .png"),
    c("report-plot-is-report", "report report.json --plot report-link.png", says="is the report"),
    # -- inspect
    c("inspect-missing", "inspect nope.log", says="no such log file"),
    c("inspect-dir", "inspect adir", says="is a directory"),
    c("inspect-garbage", "inspect garbage.log", says="all 50 unreadable"),
    c("inspect-empty", "inspect empty.log", says="empty"),
    c("inspect-wrong-format", "inspect drive.log --format asc", says="read as asc"),
    c("inspect-stdin", "inspect -", says="inspect reads a file", stdin="drive.log"),
    # -- watch, run
    c("watch-unknown-interface", "watch --interface nope", says="--interface nope: unknown"),
    c("watch-bad-duration", "watch --interface virtual --duration -1", says="--duration"),
    c(
        "watch-nothing-published",
        "watch --interface virtual --channel quiet --duration 0.5",
        1,
        "no frame of apest's",
    ),
    c("run-unknown-interface", "run --interface nope", says="--interface nope: unknown"),
]
if not ROOT:  # root writes anywhere: these need an ordinary user
    CASES += [
        c(
            "json-in-read-only-dir",
            "replay drive.log -q --json ro/r.json",
            says="cannot write in ro",
        ),
        c("json-over-read-only-file", "replay drive.log -q --json readonly.json", says="read-only"),
    ]

#: what works: written where it should be, and only there
OK_CASES = [
    Case(
        "stdin-replay",
        ("replay", "-", "--json", "s.json", "-q"),
        0,
        one_line=False,
        stdin="drive.log",
        makes=("s.json",),
    ),
    Case("fleet-csv-to-stdout", ("fleet", "logs", "--out", "-"), 0, one_line=False),
    Case(
        "out-log-devnull",
        ("replay", "drive.log", "-q", "--out-log", "/dev/null"),
        0,
        one_line=False,
    ),
    Case(
        "out-log-gz",
        ("replay", "drive.log", "-q", "--out-log", "e.log.gz"),
        0,
        one_line=False,
        makes=("e.log.gz",),
    ),
]


def run_case(ws: Path, case: Case) -> subprocess.CompletedProcess[bytes]:
    stdin = None if case.stdin is None else (ws / case.stdin).read_bytes() if case.stdin else b""
    return apest(list(case.args), ws, stdin)


@pytest.mark.parametrize("case", CASES, ids=[x.id for x in CASES])
def test_a_mistake_is_one_line_and_touches_nothing(ws: Path, case: Case) -> None:
    before = snapshot(ws)
    proc = run_case(ws, case)
    err = proc.stderr.decode(errors="replace")
    assert "Traceback" not in err, err
    assert proc.returncode == case.code, err
    # dbc quirks and the like are logged on stderr too; none of these cases has any
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("apest"), err
    assert case.says in lines[0], err
    assert snapshot(ws) == before  # every input unchanged, nothing new, no temp file


@pytest.mark.parametrize("case", OK_CASES, ids=[x.id for x in OK_CASES])
def test_what_works_writes_only_its_outputs(ws: Path, case: Case) -> None:
    before = snapshot(ws)
    proc = run_case(ws, case)
    err = proc.stderr.decode(errors="replace")
    assert proc.returncode == 0 and "Traceback" not in err, err
    after = snapshot(ws)
    for name in case.makes:
        assert after.pop(name, None) is not None, name
        (ws / name).unlink()
    assert after == before
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)  # written into, never replaced


@pytest.mark.parametrize(
    ("log", "says"),
    [
        ("sparse.log", "EBS_Driver came at 10.0 Hz, far below the 100 Hz of its cycle"),
        ("gaps.log", "the frames cover 10.3 s of the 25.0 s"),  # and the ticks to idle after a gap
        ("drive.log", None),
    ],
)
@pytest.mark.parametrize("fast", [True, False])
def test_what_was_read_is_said_once(ws: Path, log: str, says: str | None, fast: bool) -> None:
    proc = apest(["replay", log, "-q", *([] if fast else ["--no-fast"])], ws)
    assert proc.returncode == 0
    err = proc.stderr.decode().splitlines()
    if says is None:
        assert err == []
    else:
        assert len(err) == 1 and err[0].startswith("apest replay: warning: ") and says in err[0]


def test_stdin_replays_as_the_file_does(ws: Path) -> None:
    import json

    a = json.loads((ws / "report.json").read_text())
    proc = apest(["replay", "-", "--json", "-", "-q"], ws, (ws / "drive.log").read_bytes())
    assert proc.returncode == 0, proc.stderr
    b = json.loads(proc.stdout)
    assert a.pop("log") == "drive.log" and b.pop("log") == "-"
    assert a == b


def test_out_log_gz_is_what_the_readers_read(ws: Path, tmp_path: Path) -> None:
    import gzip

    plain, packed = tmp_path / "e.log", tmp_path / "e.log.gz"
    for out in (plain, packed):
        assert apest(["replay", "drive.log", "-q", "--out-log", str(out)], ws).returncode == 0
    assert gzip.decompress(packed.read_bytes()) == plain.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.log", "e.log.gz"]


# -- closed pipes -------------------------------------------------------------------------

PIPED = [
    ("replay", "drive.log"),
    ("replay", "drive.log", "--out-log", "-", "-q"),
    ("replay", "drive.log", "--json", "-", "-q"),
    ("inspect", "drive.log"),
    ("report", "report.json"),
    (
        "simulate",
        "--scenario",
        "single_wheel",
        "--seed",
        "1",
        "--duration",
        "2",
        "--out",
        "p.log",
        "--truth",
        "p.json",
    ),
]


@pytest.mark.parametrize("args", PIPED, ids=[" ".join(a[:2]) + str(len(a)) for a in PIPED])
def test_a_closed_pipe_stops_quietly(ws: Path, args: tuple[str, ...]) -> None:
    """As ``apest replay drive.log | head -0``: the reader is gone before the first
    write, so every write fails; the command stops, with no traceback and no message."""
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "apest", *args],
            cwd=ws,
            stdin=subprocess.DEVNULL,
            stdout=write,
            stderr=subprocess.PIPE,
            timeout=300,
        )
    finally:
        os.close(write)
    assert proc.returncode in (0, 141), proc.stderr
    assert proc.stderr == b"", proc.stderr
    for name in ("p.log", "p.json"):
        (ws / name).unlink(missing_ok=True)


def test_head_reads_one_line_and_the_rest_goes_quietly(ws: Path) -> None:
    """``apest replay drive.log --out-log - | head -1``, as a shell runs it."""
    shell = f"{sys.executable} -m apest replay drive.log -q --out-log - | head -1"
    proc = subprocess.run(
        ["bash", "-c", f"set -o pipefail; {shell}"], cwd=ws, capture_output=True, timeout=300
    )
    assert proc.returncode in (0, 141), proc.stderr
    assert proc.stderr == b""
    assert proc.stdout.decode().count("\n") == 1 and b"#" in proc.stdout


# -- an interrupted replay leaves no half file --------------------------------------------


def test_a_stopped_replay_leaves_the_old_output_and_no_temporary_file(
    ws: Path, tmp_path: Path
) -> None:
    """SIGTERM in the middle of a replay (here: waiting for standard input)."""
    import signal

    old = tmp_path / "e.log"
    old.write_text("the old file\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "apest", "replay", "-", "-q", "--out-log", str(old)],
        cwd=ws,
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdin is not None and proc.stderr is not None
    lines = (ws / "drive.log").read_bytes().splitlines(keepends=True)
    proc.stdin.write(b"".join(lines[:2000]))
    proc.stdin.flush()
    _wait_until_read(proc)  # it replays what came and writes frames to its temporary file
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 143
    assert proc.stderr.read() == b""
    proc.stdin.close()
    assert old.read_text() == "the old file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.log"]


def _wait_until_read(proc: subprocess.Popen[bytes], timeout: float = 120.0) -> None:
    """Until the replay has taken every byte written to its standard input out of the
    pipe (FIONREAD on the pipe: what is still unread), and a moment more."""
    import fcntl
    import struct
    import termios
    import time

    assert proc.stdin is not None
    deadline = time.monotonic() + timeout  # a loaded machine starts python slowly
    buf = bytearray(4)
    while True:
        fcntl.ioctl(proc.stdin.fileno(), termios.FIONREAD, buf)
        if struct.unpack("i", buf)[0] == 0:
            break
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)


def test_an_exception_mid_replay_leaves_the_old_output(ws: Path, tmp_path: Path) -> None:
    """Both replays drop what they wrote when something stops them (here Ctrl-C at the
    first braking event): the old file stays, and no temporary file is left."""
    from apest.config import load_config
    from apest.core.event import EventResult
    from apest.replay.bulk import fast_replay_log
    from apest.replay.streaming import replay_log

    def stop(_e: EventResult) -> None:
        raise KeyboardInterrupt

    old = tmp_path / "e.log.gz"
    for replay in (fast_replay_log, replay_log):
        old.write_text("the old file\n")
        with pytest.raises(KeyboardInterrupt):
            replay(ws / "drive.log", load_config(), out_log=old, on_event=stop)
        assert old.read_text() == "the old file\n"
        assert [p.name for p in tmp_path.iterdir()] == ["e.log.gz"]


def test_ctrl_c_ends_standard_input_and_the_replay_finishes(ws: Path, tmp_path: Path) -> None:
    import json
    import signal

    from ctrl_c import default_sigint

    out = tmp_path / "r.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "apest", "replay", "-", "-q", "--json", str(out)],
        cwd=ws,
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=default_sigint,  # as a terminal's foreground job has it
    )
    assert proc.stdin is not None and proc.stderr is not None
    lines = (ws / "drive.log").read_bytes().splitlines(keepends=True)
    proc.stdin.write(b"".join(lines[:4000]))
    proc.stdin.flush()
    _wait_until_read(proc)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 0, proc.stderr.read()
    assert json.loads(out.read_text())["frames"] == 4000
    proc.stdin.close()


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--interface", "virtual", "--channel", "x", "--tick-grace-ms", "2"],
        ["replay", "drive.log", "-q", "--json", "r.json"],
        [
            "simulate",
            "--scenario",
            "all_wheels_flat",
            "--seed",
            "1",
            "--out",
            "x.log",
            "--truth",
            "t.json",
        ],
    ],
)
def test_a_command_parsed_by_its_own_parser_as_by_the_whole_one(argv: list[str]) -> None:
    """main registers the named sub-command alone (start-up); it parses the same."""
    from apest.cli import build_parser

    assert vars(build_parser(argv[0]).parse_args(argv)) == vars(build_parser().parse_args(argv))


def test_an_unknown_command_gets_every_command_to_choose_from() -> None:
    from apest.cli import COMMANDS, build_parser

    sub = next(a for a in build_parser("rnu")._actions if a.dest == "command")
    assert sorted(sub.choices) == sorted(c.rsplit(".", 1)[1] for c in COMMANDS)
