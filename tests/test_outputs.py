"""apest.io.atomic: outputs checked before the work and written whole or not at all.

The command-line cases are tests/test_cli_mistakes.py; these are the pieces: a
temporary file beside the target and a rename, the old file kept on any exception,
links written through, modes kept, compression the way the readers read it, and a
check that never fails with anything but its one-line error.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.io.atomic import AtomicOutput, Output, OutputError, check_outputs
from apest.io.logformats.textio import compression, iter_lines


def test_a_file_appears_whole_when_committed(tmp_path: Path) -> None:
    target = tmp_path / "r.json"
    out = AtomicOutput(target)
    out.write("{}\n")
    assert not target.exists()  # nothing in place while it is written
    assert [p.name.endswith(".tmp") for p in tmp_path.iterdir()] == [True]
    out.commit()
    assert target.read_text() == "{}\n"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_an_exception_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "r.json"
    target.write_text("old\n")
    with pytest.raises(KeyboardInterrupt), AtomicOutput(target) as fh:
        fh.write("new, half written")
        raise KeyboardInterrupt
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_a_symbolic_link_is_written_through_and_kept(tmp_path: Path) -> None:
    (tmp_path / "real.json").write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to("real.json")
    with AtomicOutput(link) as fh:
        fh.write("new\n")
    assert link.is_symlink() and (tmp_path / "real.json").read_text() == "new\n"


def test_a_replaced_file_keeps_its_mode(tmp_path: Path) -> None:
    target = tmp_path / "r.json"
    target.write_text("old\n")
    target.chmod(0o640)
    with AtomicOutput(target) as fh:
        fh.write("new\n")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640


def test_a_new_file_gets_the_umask_mode(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    os.umask(mask)
    with AtomicOutput(tmp_path / "r.json") as fh:
        fh.write("x")
    assert stat.S_IMODE((tmp_path / "r.json").stat().st_mode) == 0o666 & ~mask


@pytest.mark.parametrize(("name", "kind"), [("e.log.gz", "gzip"), ("e.log.xz", "xz"),
                                            ("e.log.bz2", "bzip2"), ("e.log", "")])  # fmt: skip
def test_compressed_as_the_name_says_and_read_back(tmp_path: Path, name: str, kind: str) -> None:
    target = tmp_path / name
    with AtomicOutput(target, encoding="ascii", compress=True) as fh:
        fh.write("(1.000000) can0 123#01\n(1.010000) can0 123#02\n")
    assert compression(target) == kind
    assert [x for x in iter_lines(target)] == [
        (1, "(1.000000) can0 123#01\n"),
        (2, "(1.010000) can0 123#02\n"),
    ]


def test_a_device_is_written_into_not_replaced() -> None:
    with AtomicOutput("/dev/null") as fh:
        fh.write("gone\n")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_dash_is_stdout(capsys: pytest.CaptureFixture[str]) -> None:
    with AtomicOutput("-") as fh:
        fh.write("to stdout\n")
    assert capsys.readouterr().out == "to stdout\n"


@pytest.mark.parametrize(
    ("outputs", "why"),
    [
        ([Output("--a", "x.log"), Output("--b", "./x.log")], "are the same file"),
        ([Output("--a", "-")], "cannot go to stdout"),
        ([Output("--a", "-", stdout=True), Output("--b", "-", stdout=True)], "both go to stdout"),
        ([Output("--a", "x.xlsx", (".csv",))], "must end in .csv"),
        ([Output("--a", "x.CSV", (".csv",))], None),  # the ending's case does not matter
        ([Output("--a", "x.log.gz", (".log",), compressed=True)], None),
        ([Output("--a", "x.log.gz", (".log",))], "must end in .log"),
        ([Output("--a", "x", (".log", ""))], None),
        ([Output("--a", None), Output("--b", None)], None),  # options not given
    ],
)
def test_check_outputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, outputs: list[Output], why: str | None
) -> None:
    monkeypatch.chdir(tmp_path)
    if why is None:
        check_outputs(outputs)
    else:
        with pytest.raises(OutputError, match=why):
            check_outputs(outputs)
    assert list(tmp_path.iterdir()) == []  # the writability probe leaves nothing


def test_an_input_that_does_not_exist_is_not_an_output(tmp_path: Path) -> None:
    """A missing input is the command's own error (no such log file), not this one."""
    check_outputs([Output("--json", tmp_path / "x")], [("the log", tmp_path / "x")])


names = st.lists(
    st.sampled_from(["a", "b", ".", "..", "/", "-", "~", "\\", " ", "\x00", "\n", "*", ":",
                     "/proc", "/dev/null", "é", "x.log", ".gz"]),
    max_size=8,
).map("".join)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(names, st.booleans()), max_size=4), st.lists(names, max_size=3))
def test_the_check_never_fails_but_in_one_line(
    tmp_path_factory: pytest.TempPathFactory,
    outputs: list[tuple[str, bool]],
    inputs: list[str],
) -> None:
    where = tmp_path_factory.mktemp("check")
    (where / "a").write_text("x")
    (where / "b").mkdir(exist_ok=True)
    cwd = os.getcwd()
    os.chdir(where)
    try:
        check_outputs(
            [Output(f"--o{i}", p, (".log", ""), stdout=s) for i, (p, s) in enumerate(outputs)],
            [("input", p) for p in inputs],
        )
    except OutputError as exc:  # anything else fails the test
        assert str(exc).startswith("--o")
    finally:
        os.chdir(cwd)
    assert sorted(p.name for p in where.iterdir()) == ["a", "b"]
