"""The offline install bundles of ``make bundle`` (scripts/bundle.py, scripts/install.sh).

Each bundle holds apest's wheel (its docs, DBCs, presets and systemd files as package
data), every runtime dependency as a wheel for its architecture and each supported
Python at the versions of uv.lock, a requirements file of their hashes, and
install.sh. Built twice it is the same bytes. Every wheel is for the bundle's
architecture or pure, by its tags and by the ELF header of every shared object in
it; for each architecture and Python, pip resolves the whole set from the bundle
alone (no index) with ``--require-hashes``. install.sh installs into a staging root
(``--root``: the real thing, systemd included, runs in the VM: tests/vm/
test_vm_install.py), upgrades in place keeping the configuration and the learned
state, uninstalls all but the state and what a user changed, and refuses a Python
outside the bundle's, the wrong architecture and a damaged bundle, saying what is
needed.

The first build on a machine downloads the wheels (tests/bundling.py keeps them in
the VM cache folder); later ones reuse them.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import bundling
import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name, parse_wheel_filename

REPO = bundling.REPO
PYTHONS = ("3.11", "3.12", "3.13")
ELF_MACHINE = {"x86_64": 62, "aarch64": 183}
TEXT_FILES = {"install.sh", "README", "bundle.info", "requirements.txt", "SHA256SUMS"}


@pytest.fixture(scope="module")
def bundles(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return bundling.build(tmp_path_factory.mktemp("bundles"))


def members(bundle: Path) -> dict[str, tuple[tarfile.TarInfo, bytes]]:
    """name below the top folder -> (member, content)."""
    out = {}
    with tarfile.open(bundle) as tar:
        for m in tar.getmembers():
            data = tar.extractfile(m).read() if m.isfile() else b""  # type: ignore[union-attr]
            out[m.name.partition("/")[2]] = (m, data)
    return out


def unpack(bundle: Path, dest: Path) -> Path:
    with tarfile.open(bundle) as tar:
        tar.extractall(dest, filter="data")
    return dest / bundle.name.removesuffix(".tar.gz")


def pins(requirements: str) -> list[tuple[Requirement, set[str]]]:
    out = []
    for line in requirements.replace("\\\n", " ").splitlines():
        if line.strip() and not line.startswith("#"):
            spec, *hashes = line.split("--hash=")
            out.append((Requirement(spec), {h.strip() for h in hashes}))
    return out


def env(arch: str, python: str) -> dict[str, str]:
    return {
        "python_version": python,
        "python_full_version": f"{python}.0",
        "sys_platform": "linux",
        "platform_system": "Linux",
        "platform_machine": arch,
        "implementation_name": "cpython",
        "platform_python_implementation": "CPython",
        "os_name": "posix",
    }


def lock_hashes() -> dict[tuple[str, str], set[str]]:
    """(name, version) -> the sha256 hashes of that package's wheels in uv.lock."""
    lock = tomllib.loads((REPO / "uv.lock").read_text())
    return {
        (canonicalize_name(p["name"]), p["version"]): {w["hash"] for w in p.get("wheels", [])}
        for p in lock["package"]
    }


# -- what a bundle holds ---------------------------------------------------------------


def test_two_builds_are_the_same_bytes(
    bundles: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> None:
    again = bundling.build(tmp_path_factory.mktemp("again"))
    for arch, path in bundles.items():
        first, second = path.read_bytes(), again[arch].read_bytes()
        assert hashlib.sha256(first).hexdigest() == hashlib.sha256(second).hexdigest(), arch
        assert first[4:8] == b"\0\0\0\0", "gzip header carries a time stamp"
        with tarfile.open(path) as tar:
            names = tar.getnames()
        assert names == sorted(names)  # sorted members
        listed = members(path)
        epochs = {m.mtime for m, _ in listed.values()}
        assert len(epochs) == 1, epochs
        assert {(m.uid, m.gid, m.uname, m.gname) for m, _ in listed.values()} == {
            (0, 0, "root", "root")
        }
        info = listed["bundle.info"][1].decode()
        assert f"SOURCE_DATE_EPOCH={epochs.pop()}" in info


@pytest.mark.parametrize("arch", bundling.ARCHES)
def test_the_bundle_holds_the_locked_wheels_and_their_hashes(
    bundles: dict[str, Path], arch: str
) -> None:
    listed = members(bundles[arch])
    files = {n for n, (m, _) in listed.items() if m.isfile()}
    wheels = {n.removeprefix("wheels/") for n in files if n.startswith("wheels/")}
    assert files == TEXT_FILES | {f"wheels/{w}" for w in wheels}
    assert all(w.endswith(".whl") for w in wheels)
    install = listed["install.sh"]
    assert install[1] == bundling.INSTALL_SH.read_bytes() and install[0].mode == 0o755
    # SHA256SUMS names every other file with its hash
    sums = dict(
        reversed(line.split("  ", 1)) for line in listed["SHA256SUMS"][1].decode().splitlines()
    )
    assert set(sums) == files - {"SHA256SUMS"}
    for name, digest in sums.items():
        assert hashlib.sha256(listed[name][1]).hexdigest() == digest, name
    # every pin: a version of uv.lock, each hash one of its wheels there and in wheels/
    by_hash = {f"sha256:{hashlib.sha256(listed['wheels/' + w][1]).hexdigest()}": w for w in wheels}
    locked = lock_hashes()
    requirements = pins(listed["requirements.txt"][1].decode())
    hashed = set()
    for req, hashes in requirements:
        (spec,) = req.specifier
        assert spec.operator == "==" and hashes, req
        name = canonicalize_name(req.name)
        for h in hashes:
            assert h in by_hash, (req, h)
            wheel_name, wheel_version = parse_wheel_filename(by_hash[h])[:2]
            assert (canonicalize_name(wheel_name), str(wheel_version)) == (name, spec.version)
            if name != "apest":
                assert h in locked[(name, spec.version)], f"{by_hash[h]}: not uv.lock's"
        hashed |= hashes
    pip = [w for w in wheels if w.startswith("pip-")]
    assert len(pip) == 1  # run by install.sh from its wheel, not installed
    assert {by_hash[h] for h in hashed} == wheels - set(pip)
    assert {canonicalize_name(r.name) for r, _ in requirements} >= {
        "apest",
        "numpy",
        "cantools",
        "python-can",
        "structlog",
        "tqdm",
    }


def shared_object_problems(wheel: Path | bytes, name: str, arch: str) -> list[str]:
    """Why the wheel ``name`` is not for ``arch``: its tags, or an ELF header inside."""
    tags = parse_wheel_filename(name)[3]
    pure = all(t.platform == "any" for t in tags)
    out = []
    if not pure and not all(t.platform.endswith(f"_{arch}") for t in tags):
        out.append(f"{name}: tagged {sorted(t.platform for t in tags)}")
    source = io.BytesIO(wheel) if isinstance(wheel, bytes) else wheel
    with zipfile.ZipFile(source) as zf:
        for info in zf.infolist():
            head = zf.open(info).read(20)
            if head[:4] != b"\x7fELF":
                continue
            machine = int.from_bytes(head[18:20], "little")
            if pure or machine != ELF_MACHINE[arch]:
                out.append(f"{name}: {info.filename} is ELF machine {machine}")
    return out


@pytest.mark.parametrize("arch", bundling.ARCHES)
def test_every_wheel_is_for_its_architecture_or_pure(bundles: dict[str, Path], arch: str) -> None:
    listed = members(bundles[arch])
    wheels = {n: data for n, (_, data) in listed.items() if n.endswith(".whl")}
    problems = [p for n, data in wheels.items() for p in shared_object_problems(data, n[7:], arch)]
    assert problems == []
    binary = [n for n in wheels if not n.endswith("-none-any.whl")]
    assert len(binary) >= 9, binary  # numpy, bitstruct, wrapt for three Pythons each
    # the check can fail: the other architecture's wheels do not pass it
    other = next(a for a in bundling.ARCHES if a != arch)
    assert all(shared_object_problems(wheels[n], n[7:], other) for n in binary)


@pytest.mark.parametrize("python", PYTHONS)
@pytest.mark.parametrize("arch", bundling.ARCHES)
def test_pip_resolves_every_python_from_the_bundle_alone(
    bundles: dict[str, Path], arch: str, python: str, tmp_path: Path
) -> None:
    """pip, given only the bundle (no index), the hashes and the target's platform and
    Python, finds a wheel for every pin and every dependency of each. The markers are
    decided here for the target, as pip on the target would (pip decides them for the
    Python it runs on)."""
    root = unpack(bundles[arch], tmp_path)
    reqs = tmp_path / "reqs.txt"
    kept = [
        f"{r.name}{r.specifier} " + " ".join(f"--hash={h}" for h in sorted(hashes))
        for r, hashes in pins((root / "requirements.txt").read_text())
        if r.marker is None or Marker(str(r.marker)).evaluate(env(arch, python))
    ]
    reqs.write_text("\n".join(kept) + "\n")
    (pip,) = (root / "wheels").glob("pip-*.whl")
    abi = "cp" + python.replace(".", "")
    proc = subprocess.run(
        [
            *(sys.executable, str(pip / "pip"), "--isolated", "--disable-pip-version-check"),
            *("install", "--dry-run", "--ignore-installed", "--no-index", "--require-hashes"),
            *("--find-links", str(root / "wheels"), "--only-binary=:all:"),
            *("--target", str(tmp_path / "site"), "--python-version", python),
            *("--implementation", "cp", "--abi", abi, "--platform", f"manylinux_2_28_{arch}"),
            *("--platform", f"manylinux2014_{arch}", "--root-user-action=ignore"),
            *("-r", str(reqs)),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("Would install")]
    would = {canonicalize_name(w.rsplit("-", 1)[0]) for w in line.split()[2:]}
    assert would == {canonicalize_name(k.split("=")[0]) for k in kept}


def test_the_wheel_carries_the_docs_dbcs_presets_and_unit(bundles: dict[str, Path]) -> None:
    listed = members(bundles["x86_64"])
    (wheel,) = [d for n, (_, d) in listed.items() if n.startswith("wheels/apest-")]
    with zipfile.ZipFile(io.BytesIO(wheel)) as zf:
        names = set(zf.namelist())
        unit = zf.read("apest/data/systemd/apest.service").decode()
    expected = {f"apest/data/docs/{p.name}" for p in (REPO / "docs").glob("*.md")}
    expected |= {f"apest/data/systemd/{p.name}" for p in (REPO / "systemd").iterdir()}
    expected |= {"apest/data/apest.dbc", "apest/data/j1939.dbc", "apest/data/presets/j1939.toml"}
    assert expected <= names, sorted(expected - names)
    # the unit's Documentation= is a doc that the wheel carries (install.sh puts it there)
    docs = re.findall(r"file:///opt/apest/share/doc/apest/(\S+)", unit)
    assert docs and {f"apest/data/docs/{d}" for d in docs} <= names


# -- install.sh ------------------------------------------------------------------------


def target_python() -> str:
    """A Python of the bundle's to install with: the system's, else this one."""
    for cand in ("/usr/bin/python3", sys.executable):
        probe = subprocess.run(
            [cand, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
            capture_output=True,
            text=True,
            check=False,
        )
        if probe.returncode == 0 and probe.stdout.strip() in PYTHONS:
            return cand
    pytest.skip("no Python 3.11-3.13 to install with")


def install(root: Path, bundle: Path, *args: str, code: int = 0, python: str | None = None) -> str:
    cmd = [str(bundle / "install.sh"), "--root", str(root), *args]
    if "--uninstall" not in args:
        cmd += ["--python", python or target_python()]
    proc = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env={"PATH": os.environ["PATH"], "LANG": "C.UTF-8"},
    )
    assert proc.returncode == code, f"{cmd}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout + proc.stderr


def test_install_upgrade_refuse_a_damaged_copy_uninstall(
    bundles: dict[str, Path], tmp_path: Path
) -> None:
    bundle = unpack(bundles["x86_64"], tmp_path / "unpacked")
    root = tmp_path / "root"
    out = install(root, bundle, "--channel", "vcan0")
    assert out.rstrip().endswith("Next step: systemctl enable --now apest"), out
    apest = root / "opt/apest/bin/apest"
    assert subprocess.run([apest, "--version"], capture_output=True, text=True).stdout == (
        f"apest {bundling.VERSION}\n"
    )
    # compiled once at install (the unit cannot write bytecode), the packages' tests not
    site = next((root / "opt/apest/lib").glob("python3.*/site-packages"))
    assert list((site / "apest/__pycache__").glob("engine.*.pyc"))
    assert list((site / "numpy/__pycache__").glob("__init__.*.pyc"))
    assert not list(site.glob("numpy/**/tests/__pycache__"))
    unit = root / "etc/systemd/system/apest.service"
    assert unit.read_bytes() == (REPO / "systemd/apest.service").read_bytes()
    docs = re.findall(r"^Documentation=(.*)$", unit.read_text(), re.M)
    for doc in " ".join(docs).split():
        assert (root / doc.removeprefix("file:///")).is_file(), doc
    assert (root / "etc/apest/apest.env").read_text().splitlines()[-1] == "APEST_CHANNEL=vcan0"
    # the configuration it writes is the built-in defaults, and apest takes it
    config = root / "etc/apest/apest.toml"
    probe = "import dataclasses, sys\nfrom apest.config import load_config\n"
    probe += "c = load_config(sys.argv[1]); d = load_config(None)\n"
    probe += "print(dataclasses.replace(c, source=d.source, base_dir=d.base_dir) == d)"
    check = subprocess.run(
        [root / "opt/apest/bin/python", "-c", probe, config],
        capture_output=True,
        text=True,
        check=True,
    )
    assert check.stdout.strip() == "True"
    # an installed apest decodes its own frames: its DBC from the package
    dbc = subprocess.run([apest, "dbc"], capture_output=True, text=True, check=True).stdout
    assert "BO_ 2566856832 APEST_EstimateFL: 8 APEST" in dbc

    # an upgrade: the user's configuration and the learned state are kept
    config.write_text("[daemon]\nsave_interval_s = 30.0\n")
    state = root / "var/lib/private/apest/state.json"
    state.parent.mkdir(parents=True)
    state.write_text('{"schema": 1}\n')
    (root / "var/lib/apest").symlink_to("private/apest")
    cache = root / "var/cache/private/apest/dbc-0123.json"  # the DBC layout cache
    cache.parent.mkdir(parents=True)
    cache.write_text("{}")
    (root / "var/cache/apest").symlink_to("private/apest")
    out = install(root, bundle)
    assert "apest.toml (kept)" in out and "apest.env (kept)" in out, out
    assert "learned state   /var/lib/apest (kept" in out
    assert config.read_text() == "[daemon]\nsave_interval_s = 30.0\n"
    assert not (root / "opt/apest.old").exists()
    assert subprocess.run([apest, "--version"], capture_output=True).returncode == 0

    # an upgrade from a damaged copy of the bundle is refused before anything changes
    before = sorted(p.name for p in (root / "opt/apest/bin").iterdir())
    (wheel,) = (bundle / "wheels").glob("cantools-*.whl")
    good = wheel.read_bytes()
    data = bytearray(good)
    data[100] ^= 0xFF
    wheel.write_bytes(bytes(data))
    out = install(root, bundle, code=1)
    assert f"damaged or missing: wheels/{wheel.name}" in out, out
    assert sorted(p.name for p in (root / "opt/apest/bin").iterdir()) == before
    # past that check (SHA256SUMS made to match), pip's --require-hashes refuses the
    # wheel, and the previous install is put back
    sums = bundle / "SHA256SUMS"
    original = sums.read_text()
    line = f"{hashlib.sha256(good).hexdigest()}  wheels/{wheel.name}"
    assert line in original
    sums.write_text(
        original.replace(line, f"{hashlib.sha256(bytes(data)).hexdigest()}  wheels/{wheel.name}")
    )
    out = install(root, bundle, code=1)
    assert "THESE PACKAGES DO NOT MATCH THE HASHES" in out, out
    assert "the previous install is back in /opt/apest" in out
    assert not (root / "opt/apest.old").exists()
    assert subprocess.run([apest, "--version"], capture_output=True).returncode == 0
    assert config.read_text() == "[daemon]\nsave_interval_s = 30.0\n"

    # uninstall: everything but the state and the configuration the user changed
    out = install(root, bundle, "--uninstall")
    assert "kept /etc/apest/apest.toml: changed since install.sh wrote it" in out, out
    assert "The learned state is kept in /var/lib/apest" in out
    assert "rm -rf /var/lib/private/apest /var/lib/apest" in out
    left = sorted(
        str(p.relative_to(root)) for p in root.rglob("*") if p.is_symlink() or not p.is_dir()
    )
    # the layout cache goes: only a shortcut, rebuilt at the next start
    assert "/var/cache/private/apest /var/cache/apest" in out, out
    assert left == ["etc/apest/apest.toml", "var/lib/apest", "var/lib/private/apest/state.json"]
    assert state.read_text() == '{"schema": 1}\n'
    # and again: nothing left to remove, still says where the state is
    out = install(root, bundle, "--uninstall")
    assert "apest is not installed" in out and "/var/lib/apest" in out


@pytest.mark.parametrize(
    ("probe", "says"),
    [
        ("3.10", "is Python 3.10, too old: apest needs Python 3.11 or newer"),
        ("2.7", "is Python 2.7, too old: apest needs Python 3.11 or newer"),
        ("3.14", "this bundle has wheels for Python 3.11, 3.12, 3.13 only"),
        ("3.12|3.12.1|-|venv|/usr/bin/python3", "C library is not glibc"),
        ("3.12|3.12.1|glibc 2.17|venv|/usr/bin/python3", "has glibc 2.17: the bundle's"),
        ("3.11|3.11.2|glibc 2.36|-|/usr/bin/python3", "has no venv module"),
    ],
)
def test_install_refuses_a_python_it_cannot_run_on(
    bundles: dict[str, Path], tmp_path: Path, probe: str, says: str
) -> None:
    """A stand-in python3 answers install.sh's one question (version, C library, venv)."""
    bundle = unpack(bundles["x86_64"], tmp_path / "unpacked")
    fake = tmp_path / "python3"
    fake.write_text(f"#!/bin/sh\necho '{probe}'\n")
    fake.chmod(0o755)
    out = install(tmp_path / "root", bundle, code=1, python=str(fake))
    assert says in out, out
    assert len(out.strip().splitlines()) == 1, out
    assert not (tmp_path / "root/opt").exists()


def test_install_refuses_the_wrong_architecture(bundles: dict[str, Path], tmp_path: Path) -> None:
    machine = os.uname().machine
    other = next(a for a in bundling.ARCHES if a != machine)
    bundle = unpack(bundles[other], tmp_path / "unpacked")
    out = install(tmp_path / "root", bundle, code=1)
    assert f"this bundle is for {other} and this machine is {machine}" in out, out
    assert f"use apest-{bundling.VERSION}-linux-{machine}.tar.gz" in out


def test_install_leaves_a_foreign_opt_apest_alone(bundles: dict[str, Path], tmp_path: Path) -> None:
    bundle = unpack(bundles["x86_64"], tmp_path / "unpacked")
    root = tmp_path / "root"
    (root / "opt/apest").mkdir(parents=True)
    (root / "opt/apest/notes.txt").write_text("someone else's\n")
    out = install(root, bundle, code=1)
    assert "/opt/apest exists and is not an apest install" in out, out
    assert [p.name for p in (root / "opt/apest").iterdir()] == ["notes.txt"]
    assert not (root / "etc").exists()


def test_gzip_member_is_not_named(bundles: dict[str, Path]) -> None:
    """No file name (the temporary one) in the gzip header: FNAME flag unset."""
    head = bundles["aarch64"].read_bytes()[:10]
    assert head[:2] == b"\x1f\x8b" and not head[3] & 0x08
    with gzip.open(bundles["aarch64"]) as gz:
        assert gz.read(512)


def test_the_tools_are_pinned_with_hashes() -> None:
    text = (REPO / "scripts" / "bundle-tools.txt").read_text()
    for tool in ("pip", "setuptools"):
        assert re.search(rf"^{tool}==\S+ \\\n    --hash=sha256:[0-9a-f]{{64}}", text, re.M), tool


def test_the_builders_examples() -> None:
    """scripts/bundle.py's doctests (make test's --doctest-modules covers apest/ only)."""
    import doctest
    import importlib.util

    spec = importlib.util.spec_from_file_location("bundle_script", bundling.BUNDLE_PY)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bundle_script"] = module
    spec.loader.exec_module(module)
    failed, tried = doctest.testmod(module)
    assert tried >= 4 and failed == 0
