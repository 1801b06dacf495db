"""Optional packages that are not installed: one line naming the extra, exit 2, no traceback.

Each case hides the package from this process (``sys.modules[name] = None`` makes
its import fail as if it were not installed) and runs the command in-process. The
package is checked before the work: no replay, no drive, nothing written (the
installed-wheel case is tests/test_package.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import synthlog

from apest.cli import main
from apest.extras import MissingExtra, require

HIDE = {
    "plot": ("matplotlib", "matplotlib.pyplot", "matplotlib.lines"),
    "fleet": ("dask", "dask.distributed", "distributed"),
    "parquet": ("pyarrow", "pyarrow.parquet"),
}


def hide(monkeypatch: pytest.MonkeyPatch, extra: str) -> None:
    for name in HIDE[extra]:
        monkeypatch.setitem(sys.modules, name, None)


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("extras")
    (root / "logs" / "truck1").mkdir(parents=True)
    synthlog.write(root / "logs" / "truck1" / "a.log", synthlog.Drive(events=3))
    return root / "logs"


def the_line(err: str, package: str, extra: str, command: str) -> None:
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        f"apest {command}: {package} is not installed: pip install 'apest[{extra}]'"
    )


def test_require_names_the_package_and_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    hide(monkeypatch, "plot")
    with pytest.raises(MissingExtra) as info:
        require("matplotlib.pyplot", "plot")
    assert (info.value.package, info.value.extra) == ("matplotlib", "plot")


def test_a_broken_dependency_of_an_installed_package_is_not_hidden(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pkg = tmp_path / "apest_fake_extra"  # installed, but needs something that is not
    pkg.mkdir()
    (pkg / "__init__.py").write_text("import apest_missing_dependency_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ImportError) as info:
        require("apest_fake_extra", "plot")
    assert not isinstance(info.value, MissingExtra)
    assert info.value.name == "apest_missing_dependency_xyz"


def test_fleet_plot_without_matplotlib_fails_before_any_replay(
    fleet_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    hide(monkeypatch, "plot")
    monkeypatch.setattr("apest.fleet.run.run_fleet", lambda *a, **k: pytest.fail("replayed"))
    out, png = tmp_path / "fleet.csv", tmp_path / "fleet.png"
    assert main(["fleet", str(fleet_dir), "--out", str(out), "--plot", str(png)]) == 2
    cap = capsys.readouterr()
    the_line(cap.err, "matplotlib", "plot", "fleet")
    assert cap.out == "" and not out.exists() and not png.exists()


def test_report_plot_without_matplotlib(
    fleet_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    report = tmp_path / "r.json"
    log = next(fleet_dir.rglob("*.log"))
    assert main(["replay", str(log), "--json", str(report), "--quiet"]) == 0
    hide(monkeypatch, "plot")
    assert main(["report", str(report), "--plot", str(tmp_path / "r.png")]) == 2
    the_line(capsys.readouterr().err, "matplotlib", "plot", "report")


def test_demo_without_matplotlib_fails_before_the_drive(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    hide(monkeypatch, "plot")
    monkeypatch.setattr("apest.sim.output.write_outputs", lambda *a, **k: pytest.fail("ran"))
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--minutes", "1"]) == 2
    cap = capsys.readouterr()
    the_line(cap.err, "matplotlib", "plot", "demo")
    assert cap.out == "" and not out.exists()


def test_fleet_on_dask_without_dask_fails_before_any_replay(
    fleet_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    hide(monkeypatch, "fleet")
    monkeypatch.setattr("apest.fleet.run.run_fleet", lambda *a, **k: pytest.fail("replayed"))
    out = tmp_path / "fleet.csv"
    assert main(["fleet", str(fleet_dir), "--out", str(out), "--dask", "local"]) == 2
    the_line(capsys.readouterr().err, "dask", "fleet", "fleet")
    assert not out.exists()
