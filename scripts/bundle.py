#!/usr/bin/env python3
"""``make bundle``: offline install bundles of apest, built from uv.lock.

For each architecture (x86_64, aarch64) this writes
``dist/apest-VERSION-linux-ARCH.tar.gz``, which holds::

    apest-VERSION-linux-ARCH/
        install.sh        the installer (scripts/install.sh), run as root on the target
        README            what to do with it
        bundle.info       version, architecture, Pythons, glibc (read by install.sh)
        requirements.txt  every wheel below, pinned, with its sha256 (pip --require-hashes)
        SHA256SUMS        every other file's sha256 (install.sh checks them first)
        wheels/           apest's wheel, each runtime dependency for ARCH and every
                          supported Python at the versions of uv.lock, and pip

Building needs the package index (PyPI); installing does not (docs/daemon.md). The
dependencies are exported from uv.lock with their hashes (``uv export``), narrowed per
target by their markers and downloaded by pip with ``--require-hashes`` for that
platform and Python; pip itself and setuptools (which builds apest's wheel) are pinned
with hashes in scripts/bundle-tools.txt.

A bundle is reproducible: the wheel is built from a copy of the checkout's files with
SOURCE_DATE_EPOCH (default: the last commit's time), and the tar has sorted members,
the same time on every member, owner root and modes 0644/0755, and gzip without a
time stamp, so building twice gives the same bytes. The downloads are kept in
``--cache`` (default build/bundle-cache) and checked against the lock's hashes when
reused. The build's time and the bundles' sizes are printed and written to
``dist/bundle-build.json``.

    .venv/bin/python scripts/bundle.py [--arch x86_64] [--python 3.11] [--out dist]
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.tags import Tag
from packaging.utils import canonicalize_name, parse_wheel_filename

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / "scripts" / "bundle-tools.txt"
INSTALL_SH = REPO / "scripts" / "install.sh"

ARCHES = ("x86_64", "aarch64")
#: the Pythons a bundle has wheels for (requires-python is >=3.11; docs/daemon.md)
PYTHONS = ("3.11", "3.12", "3.13")
#: the newest glibc a wheel may need: 2.28 is Debian 10 and Yocto 2.6 (manylinux_2_28)
MAX_GLIBC = 28
#: ELF e_machine of each architecture (the wheels' shared objects are checked against it)
ELF_MACHINE = {"x86_64": 62, "aarch64": 183}
#: before SOURCE_DATE_EPOCH or a git commit: 1980-01-01, the oldest time a zip can hold
FALLBACK_EPOCH = 315532800


class BundleError(RuntimeError):
    """A bundle cannot be built as asked: one line saying why."""


# -- the lock's requirements ------------------------------------------------------------


@dataclass(frozen=True)
class Pin:
    """One line of ``uv export``: ``name==version ; marker`` and the lock's hashes."""

    name: str
    version: str
    marker: str | None
    hashes: frozenset[str]

    def applies(self, arch: str, python: str) -> bool:
        """Whether the marker holds on Linux/CPython ``python`` on ``arch``.

        >>> pin = Pin("numpy", "2.4.6", "python_full_version < '3.12'", frozenset())
        >>> pin.applies("aarch64", "3.11"), pin.applies("aarch64", "3.12")
        (True, False)
        """
        if self.marker is None:
            return True
        marker = Marker(self.marker)
        # a marker that tells patch releases apart cannot be decided for "3.11": refuse
        first, last = (marker.evaluate(target_env(arch, python, p)) for p in ("0", "99"))
        if first != last:
            raise BundleError(
                f"{self.name}: marker {self.marker!r} depends on the patch release of Python"
            )
        return first


def target_env(arch: str, python: str, patch: str = "0") -> dict[str, str]:
    """The marker environment of CPython ``python`` on Linux/``arch`` (glibc)."""
    return {
        "implementation_name": "cpython",
        "implementation_version": f"{python}.{patch}",
        "os_name": "posix",
        "platform_machine": arch,
        "platform_python_implementation": "CPython",
        "platform_system": "Linux",
        "platform_release": "",
        "platform_version": "",
        "python_full_version": f"{python}.{patch}",
        "python_version": python,
        "sys_platform": "linux",
    }


def parse_pins(text: str) -> list[Pin]:
    """The pins of a hashed requirements file (``uv export``, ``uv pip compile``).

    >>> text = "numpy==2.4.6 ; python_full_version < '3.12' \\\\\\n    --hash=sha256:ab\\n"
    >>> parse_pins(text)[0].name, parse_pins(text)[0].hashes
    ('numpy', frozenset({'sha256:ab'}))
    """
    pins = []
    for line in text.replace("\\\n", " ").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        spec, *hashes = (part.strip() for part in line.split("--hash="))
        req = Requirement(spec)
        versions = [s.version for s in req.specifier if s.operator == "=="]
        if len(versions) != 1 or len(req.specifier) != 1 or not hashes:
            raise BundleError(f"not one pinned, hashed version: {line[:80]}")
        pins.append(
            Pin(
                canonicalize_name(req.name),
                versions[0],
                str(req.marker) if req.marker else None,
                frozenset(h.split()[0] for h in hashes),
            )
        )
    return pins


# -- platforms and wheels ---------------------------------------------------------------


def platforms(arch: str) -> list[str]:
    """pip ``--platform`` tags a glibc <= 2.MAX_GLIBC Linux on ``arch`` takes."""
    tags = [f"manylinux_2_{minor}_{arch}" for minor in range(MAX_GLIBC, 16, -1)]
    tags.append(f"manylinux2014_{arch}")
    if arch == "x86_64":
        tags += [f"manylinux_2_{minor}_{arch}" for minor in range(16, 4, -1)]
        tags += ["manylinux2010_x86_64", "manylinux1_x86_64"]
    return tags


def wheel_tags(name: str) -> frozenset[Tag]:
    return parse_wheel_filename(name)[3]


def wheel_glibc(name: str) -> tuple[int, int] | None:
    """The oldest glibc a wheel runs on (None for a pure wheel).

    >>> wheel_glibc("numpy-2.4.6-cp311-cp311-manylinux_2_27_aarch64.manylinux_2_28_aarch64.whl")
    (2, 27)
    >>> wheel_glibc("wrapt-1.17.3-cp311-cp311-manylinux1_x86_64.manylinux_2_28_x86_64.whl")
    (2, 5)
    """
    legacy = {"1": (2, 5), "2010": (2, 12), "2014": (2, 17)}
    found = []
    for tag in wheel_tags(name):
        if tag.platform == "any":
            return None
        if m := re.match(r"manylinux_(\d+)_(\d+)_", tag.platform):
            found.append((int(m.group(1)), int(m.group(2))))
        elif m := re.match(r"manylinux(1|2010|2014)_", tag.platform):
            found.append(legacy[m.group(1)])
        else:
            raise BundleError(f"{name}: not a manylinux or pure wheel ({tag.platform})")
    return min(found)


def wheel_arch_problem(path: Path, arch: str) -> str | None:
    """Why the wheel at ``path`` is not for ``arch`` (its tags, and every shared object
    inside by its ELF header), or None if it is, or is pure."""
    tags = wheel_tags(path.name)
    pure = all(t.platform == "any" for t in tags)
    if not pure and not all(t.platform.endswith(f"_{arch}") for t in tags):
        return f"{path.name}: tagged {sorted(t.platform for t in tags)}, not {arch}"
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if not re.search(r"\.so(\.\d+)*$", info.filename):
                continue
            if pure:
                return f"{path.name}: a pure wheel with a shared object {info.filename}"
            head = zf.open(info).read(20)
            if head[:4] != b"\x7fELF":
                return f"{path.name}: {info.filename} is not an ELF file"
            machine = int.from_bytes(head[18:20], "little" if head[5] == 1 else "big")
            if machine != ELF_MACHINE[arch]:
                return f"{path.name}: {info.filename} is ELF machine {machine}, not {arch}"
    return None


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- the build --------------------------------------------------------------------------


@dataclass
class Tools:
    uv: str
    pip: list[str]  # the pinned pip, run from its wheel
    pip_wheel: Path


@dataclass
class Target:
    """The wheels of one architecture, for every supported Python."""

    arch: str
    wheels: dict[str, Path] = field(default_factory=dict)  # file name -> path
    used: dict[Pin, set[str]] = field(default_factory=dict)  # pin -> bundled hashes


def run(cmd: Sequence[str], *, env: dict[str, str] | None = None, cwd: Path | None = None) -> str:
    proc = subprocess.run(list(cmd), capture_output=True, text=True, env=env, cwd=cwd, check=False)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
        raise BundleError(f"{' '.join(cmd[:4])} ... failed (exit {proc.returncode}):\n{tail}")
    return proc.stdout


def find_uv() -> str:
    for cand in (os.environ.get("APEST_UV"), str(REPO / ".tools" / "bin" / "uv")):
        if cand and Path(cand).is_file():
            return cand
    found = shutil.which("uv")
    if found is None:
        raise BundleError("uv not found: run `make bundle` (it installs .tools/bin/uv)")
    return found


def bootstrap_pip(uv: str) -> list[str]:
    """A pip to fetch the pinned pip with: the one next to uv (.tools), or this Python's."""
    for python in (Path(uv).parent / "python", Path(sys.executable)):
        probe = subprocess.run(
            [str(python), "-m", "pip", "--version"], capture_output=True, check=False
        )
        if probe.returncode == 0:
            return [str(python), "-m", "pip"]
    raise BundleError("no pip to start from: run `make bundle` (it installs .tools)")


def get_tools(cache: Path) -> Tools:
    uv = find_uv()
    pins = {p.name: p for p in parse_pins(TOOLS.read_text())}
    pip_pin = pins["pip"]
    dest = cache / "tools"
    wheel = dest / f"pip-{pip_pin.version}-py3-none-any.whl"
    if not (wheel.is_file() and f"sha256:{sha256(wheel)}" in pip_pin.hashes):
        dest.mkdir(parents=True, exist_ok=True)
        req = dest / "pip.txt"
        req.write_text(pin_line(pip_pin, pip_pin.hashes, marker=False) + "\n")
        run(
            [
                *bootstrap_pip(uv),
                *(
                    "--isolated",
                    "--disable-pip-version-check",
                    "download",
                    "--no-deps",
                    "--require-hashes",
                ),
                *("--only-binary=:all:", "-q", "-d", str(dest), "-r", str(req)),
            ]
        )
        if f"sha256:{sha256(wheel)}" not in pip_pin.hashes:
            raise BundleError(f"{wheel.name}: not the hash of {TOOLS.name}")
    return Tools(uv, [sys.executable, str(wheel / "pip")], wheel)


def pin_line(pin: Pin, hashes: Iterable[str], *, marker: bool = True) -> str:
    line = f"{pin.name}=={pin.version}"
    if marker and pin.marker:
        line += f" ; {pin.marker}"
    return line + "".join(f" \\\n    --hash={h}" for h in sorted(hashes))


def locked_pins(uv: str) -> list[Pin]:
    """apest's runtime dependencies as uv.lock pins them (no extras, no dev tools)."""
    text = run(
        [
            *(uv, "export", "--frozen", "--no-dev", "--no-emit-project", "--no-header"),
            *("--format", "requirements-txt", "--project", str(REPO), "-q"),
        ],
        env=dict(os.environ, UV_PYTHON_DOWNLOADS="never"),
    )
    return parse_pins(text)


def download(tools: Tools, pins: list[Pin], arch: str, python: str, cache: Path) -> list[Path]:
    """The wheels of ``pins`` for CPython ``python`` on Linux/``arch``: downloaded by the
    pinned pip with the lock's hashes, or reused from ``cache`` after checking them."""
    want = [p for p in pins if p.applies(arch, python)]
    req = "".join(pin_line(p, p.hashes, marker=False) + "\n" for p in want)
    plats = platforms(arch)
    key = hashlib.sha256("\n".join([req, *plats, tools.pip_wheel.name]).encode()).hexdigest()
    dest = cache / "wheels" / f"{arch}-cp{python.replace('.', '')}-{key[:16]}"
    done = dest / ".complete"
    if not done.is_file():
        shutil.rmtree(dest, ignore_errors=True)
        dest.mkdir(parents=True)
        (dest / "requirements.txt").write_text(req)
        abi = f"cp{python.replace('.', '')}"
        run(
            [
                *tools.pip,
                *(
                    "--isolated",
                    "--disable-pip-version-check",
                    "download",
                    "--no-deps",
                    "--require-hashes",
                ),
                *("--only-binary=:all:", "--implementation", "cp", "--abi", abi),
                *("--python-version", python, *(f"--platform={p}" for p in plats)),
                *("-q", "-d", str(dest), "-r", str(dest / "requirements.txt")),
            ]
        )
        done.write_text("")
    files = sorted(dest.glob("*.whl"))
    by_name: dict[str, list[Path]] = {}
    for f in files:
        by_name.setdefault(canonicalize_name(parse_wheel_filename(f.name)[0]), []).append(f)
    for p in want:
        got = by_name.pop(p.name, [])
        if len(got) != 1 or f"sha256:{sha256(got[0])}" not in p.hashes:
            raise BundleError(f"{dest}: not one wheel of {p.name} with a hash of uv.lock: {got}")
    if by_name:
        raise BundleError(f"{dest}: wheels nothing asked for: {sorted(by_name)}")
    return files


def build_wheel(tools: Tools, epoch: int, work: Path) -> Path:
    """apest's wheel, built by the pinned setuptools from a copy of the checkout's files
    (tracked and new ones, not ignored ones: no stale build/ or egg-info gets in)."""
    src = work / "src"
    src.mkdir()
    listed = subprocess.run(
        ["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        capture_output=True,
        check=False,
    )
    if listed.returncode != 0:
        raise BundleError("the bundle is built from a git checkout (git ls-files failed)")
    for rel in sorted({r for r in listed.stdout.decode().split("\0") if r}):
        s, d = REPO / rel, src / rel
        if not s.exists() and not s.is_symlink():
            continue  # deleted, not yet committed
        d.parent.mkdir(parents=True, exist_ok=True)
        if s.is_symlink():
            d.symlink_to(os.readlink(s))
        else:
            shutil.copy2(s, d)
    out = work / "wheel"
    env = dict(os.environ, SOURCE_DATE_EPOCH=str(epoch), UV_PYTHON_DOWNLOADS="never")
    run(
        [
            *(tools.uv, "build", "--wheel", "-q", "--out-dir", str(out)),
            *("--build-constraints", str(TOOLS), "--require-hashes", str(src)),
        ],
        env=env,
    )
    (wheel,) = out.glob("apest-*.whl")
    return wheel


def source_date_epoch() -> int:
    if os.environ.get("SOURCE_DATE_EPOCH"):
        return int(os.environ["SOURCE_DATE_EPOCH"])
    proc = subprocess.run(
        ["git", "-C", str(REPO), "log", "-1", "--format=%ct"],
        capture_output=True,
        text=True,
        check=False,
    )
    return (
        int(proc.stdout.strip())
        if proc.returncode == 0 and proc.stdout.strip()
        else (FALLBACK_EPOCH)
    )


def readme(version: str, arch: str, pythons: Sequence[str], glibc: tuple[int, int]) -> str:
    return f"""apest {version}, offline install bundle for Linux {arch}

Needs: Python {", ".join(pythons)} (python3 with its venv module; no pip, no network),
glibc {glibc[0]}.{glibc[1]} or newer, systemd.

    tar xzf apest-{version}-linux-{arch}.tar.gz
    cd apest-{version}-linux-{arch}
    sudo ./install.sh              # --help for the options; run again to upgrade
    sudo systemctl enable --now apest

install.sh creates /opt/apest from the wheels here alone (pip --no-index
--require-hashes), installs /etc/systemd/system/apest.service, /etc/apest/apest.toml
and /etc/apest/apest.env (kept if present) and the docs in
/opt/apest/share/doc/apest/ (start with daemon.md). `./install.sh --uninstall`
removes it all but the learned state (/var/lib/apest).
"""


def assemble(
    target: Target,
    apest_wheel: Path,
    tools: Tools,
    version: str,
    pythons: Sequence[str],
    epoch: int,
    out: Path,
) -> Path:
    """Write ``out/apest-VERSION-linux-ARCH.tar.gz`` byte for byte reproducibly."""
    arch = target.arch
    top = f"apest-{version}-linux-{arch}"
    wheels = dict(target.wheels)
    wheels[apest_wheel.name] = apest_wheel
    wheels[tools.pip_wheel.name] = tools.pip_wheel
    for path in wheels.values():
        if (problem := wheel_arch_problem(path, arch)) is not None:
            raise BundleError(problem)
    glibcs = [g for p in wheels.values() if (g := wheel_glibc(p.name)) is not None]
    glibc = max(glibcs, default=(2, 17))
    apest_pin = Pin("apest", version, None, frozenset({f"sha256:{sha256(apest_wheel)}"}))
    lines = [pin_line(apest_pin, apest_pin.hashes)]
    lines += [pin_line(p, h) for p, h in sorted(target.used.items(), key=lambda i: i[0].name)]
    requirements = (
        f"# apest {version} and its runtime dependencies at the versions of uv.lock, for\n"
        f"# Linux {arch} and CPython {', '.join(pythons)}: each hash is a wheel in wheels/.\n"
        "# install.sh: pip install --no-index --find-links wheels --require-hashes -r this\n"
        + "".join(line + "\n" for line in lines)
    )
    info = (
        f"# read by install.sh\nAPEST_VERSION={version}\nBUNDLE_ARCH={arch}\n"
        f'BUNDLE_PYTHONS="{" ".join(pythons)}"\nBUNDLE_GLIBC={glibc[0]}.{glibc[1]}\n'
        f"BUNDLE_PIP=wheels/{tools.pip_wheel.name}\nSOURCE_DATE_EPOCH={epoch}\n"
    )
    files: dict[str, bytes | Path] = {
        "install.sh": INSTALL_SH,
        "README": readme(version, arch, pythons, glibc).encode(),
        "bundle.info": info.encode(),
        "requirements.txt": requirements.encode(),
    }
    files.update({f"wheels/{name}": path for name, path in wheels.items()})
    sums = "".join(
        f"{hashlib.sha256(c).hexdigest() if isinstance(c, bytes) else sha256(c)}  {name}\n"
        for name, c in sorted(files.items())
    )
    files["SHA256SUMS"] = sums.encode()

    out.mkdir(parents=True, exist_ok=True)
    final = out / f"{top}.tar.gz"
    tmp = out / f".{final.name}.tmp{os.getpid()}"
    with (
        open(tmp, "wb") as raw,
        gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0, compresslevel=9) as gz,
        tarfile.open(fileobj=gz, mode="w", format=tarfile.PAX_FORMAT) as tar,
    ):
        entries: dict[str, bytes | Path | None] = {top: None, f"{top}/wheels": None}
        entries.update({f"{top}/{name}": content for name, content in files.items()})
        for path in sorted(entries):
            content = entries[path]
            if content is None:
                tar.addfile(member(path, tarfile.DIRTYPE, 0o755, 0, epoch))
                continue
            data = content if isinstance(content, bytes) else content.read_bytes()
            mode = 0o755 if path.endswith("/install.sh") else 0o644
            tar.addfile(member(path, tarfile.REGTYPE, mode, len(data), epoch), io.BytesIO(data))
    tmp.replace(final)
    return final


def member(name: str, kind: bytes, mode: int, size: int, epoch: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type, info.mode, info.size, info.mtime = kind, mode, size, epoch
    info.uid = info.gid = 0
    info.uname = info.gname = "root"
    return info


def build(
    arches: Sequence[str], pythons: Sequence[str], out: Path, cache: Path
) -> dict[str, object]:
    started = time.monotonic()
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    version = project["version"]
    from packaging.specifiers import SpecifierSet

    supported = SpecifierSet(project["requires-python"])
    for py in pythons:
        if f"{py}.0" not in supported:
            raise BundleError(f"Python {py}: apest requires {supported}")
    epoch = source_date_epoch()
    tools = get_tools(cache)
    pins = locked_pins(tools.uv)
    targets = []
    for arch in arches:
        target = Target(arch)
        for py in pythons:
            for path in download(tools, pins, arch, py, cache):
                target.wheels.setdefault(path.name, path)
                name, ver = parse_wheel_filename(path.name)[:2]
                pin = next(
                    p
                    for p in pins
                    if (p.name, p.version) == (canonicalize_name(name), str(ver))
                    and p.applies(arch, py)
                )
                target.used.setdefault(pin, set()).add(f"sha256:{sha256(path)}")
        targets.append(target)
    with tempfile.TemporaryDirectory(prefix="apest-bundle-") as work:
        wheel = build_wheel(tools, epoch, Path(work))
        written = [assemble(t, wheel, tools, version, pythons, epoch, out) for t in targets]
    record: dict[str, object] = {
        "version": version,
        "source_date_epoch": epoch,
        "pythons": list(pythons),
        "build_s": round(time.monotonic() - started, 1),
        "bundles": [
            {
                "file": p.name,
                "bytes": p.stat().st_size,
                "sha256": sha256(p),
                "wheels": len(t.wheels) + 2,
            }
            for p, t in zip(written, targets, strict=True)
        ],
    }
    tmp = out / f".bundle-build.json.tmp{os.getpid()}"
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(out / "bundle-build.json")
    return record


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="scripts/bundle.py",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        epilog="docs/daemon.md, Install, says what the bundle holds and how to install it.",
    )
    ap.add_argument(
        "--arch", action="append", choices=ARCHES, help="one architecture (repeat; default both)"
    )
    ap.add_argument(
        "--python",
        action="append",
        metavar="X.Y",
        help=f"one supported Python (repeat; default {' '.join(PYTHONS)})",
    )
    ap.add_argument("--out", type=Path, default=REPO / "dist", help="where the bundles go")
    ap.add_argument(
        "--cache",
        type=Path,
        default=REPO / "build" / "bundle-cache",
        help="downloaded wheels, reused once their hashes check (default build/bundle-cache)",
    )
    args = ap.parse_args(argv)
    arches = tuple(dict.fromkeys(args.arch or ARCHES))
    pythons = tuple(dict.fromkeys(args.python or PYTHONS))
    try:
        record = build(arches, pythons, args.out.resolve(), args.cache.resolve())
    except BundleError as exc:
        print(f"bundle: {exc}", file=sys.stderr)
        return 1
    for b in record["bundles"]:  # type: ignore[attr-defined]
        print(f"bundle: {args.out / b['file']}  {b['bytes'] / 1e6:.1f} MB  {b['wheels']} wheels")
        print(f"        sha256 {b['sha256']}")
    print(
        f"bundle: built in {record['build_s']} s (SOURCE_DATE_EPOCH={record['source_date_epoch']})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
