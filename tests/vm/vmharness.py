#!/usr/bin/env python3
"""Run a shell script inside a small QEMU VM that has real SocketCAN.

The host kernel of the dev/CI machines has no AF_CAN, so tests that need a real
vcan, the real can-utils or a real systemd boot a Debian kernel under QEMU (TCG)
with a tiny busybox initramfs. The guest sees the host's root file system
read-only over 9p with a tmpfs overlay on top (so it can write anywhere without
touching the host), plus one read-write 9p share: the caller's ``outdir``,
mounted at ``/vmout`` in the guest. See docs/vm.md.

Library use::

    from vmharness import run_in_vm
    res = run_in_vm("modprobe vcan && ip link add dev vcan0 type vcan",
                    outdir=tmp_path, timeout=120)
    res.check()

Command line::

    python tests/vm/vmharness.py --script FILE [--outdir DIR] [--systemd] [--unit FILE ...]
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import gzip
import hashlib
import lzma
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
GUEST_OUT = "/vmout"
TEST_TARGET = "apest-test.target"
RUNNER_UNIT = "apest-test-runner.service"

# Modules the initramfs needs to reach the 9p shares and build the overlay, in
# load order. Their dependencies (from modules.dep) are added in front; a module
# that is built in or absent in this kernel is skipped.
INITRAMFS_MODULES = (
    "virtio_ring",
    "virtio",
    "virtio_pci_modern_dev",
    "virtio_pci_legacy_dev",
    "virtio_pci",
    "netfs",
    "fscache",
    "9pnet",
    "9pnet_virtio",
    "9p",
    "overlay",
)

BUSYBOX_CANDIDATES = ("/bin/busybox", "/usr/bin/busybox")
QEMU = "qemu-system-x86_64"

# Markers the guest prints on the serial console; the host parses them.
MARK_START = "APEST-VM-START"
MARK_EXIT = "APEST-VM-EXIT"


class VmUnavailable(RuntimeError):
    """The host lacks what is needed to boot the VM (qemu, kernel, busybox)."""


class VmError(RuntimeError):
    """The guest script failed, or the VM timed out."""


@dataclass
class VmResult:
    """What a VM run left behind."""

    returncode: int | None  # exit status of the guest script; None if it never finished
    console: str  # the whole serial console (kernel, init, script output)
    output: str  # stdout+stderr of the guest script alone
    outdir: Path  # host folder shared read-write with the guest (at /vmout)
    timed_out: bool
    duration_s: float  # wall time of the qemu process
    boot_s: float | None  # guest uptime when the script started
    qemu_cmd: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.timed_out

    def check(self) -> VmResult:
        """Raise VmError with the tail of the console unless the script exited 0."""
        if not self.ok:
            what = "timed out" if self.timed_out else f"exited {self.returncode}"
            tail = "\n".join(self.console.splitlines()[-80:])
            raise VmError(
                f"guest script {what} after {self.duration_s:.0f} s\n--- console tail ---\n{tail}"
            )
        return self


# --------------------------------------------------------------------------- host discovery


def cache_dir() -> Path:
    """Where the initramfs and per-run control folders live (gitignored)."""
    env = os.environ.get("APEST_VM_CACHE")
    path = Path(env) if env else REPO / ".vmcache"
    path.mkdir(parents=True, exist_ok=True)
    ignore = path / ".gitignore"
    if not ignore.exists():  # keep the cache out of git even before .gitignore lists it
        ignore.write_text("*\n")
    return path


def _version_key(v: str) -> list[tuple[int, int | str]]:
    return [(0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"[.\-+~]", v)]


def find_kernel() -> tuple[str, Path, Path]:
    """(version, vmlinuz, modules dir) of the newest installed kernel with vcan."""
    wanted = os.environ.get("APEST_VM_KERNEL")
    found: list[tuple[str, Path, Path]] = []
    for vmlinuz in Path("/boot").glob("vmlinuz-*"):
        ver = vmlinuz.name.removeprefix("vmlinuz-")
        moddir = Path("/lib/modules") / ver
        if wanted and ver != wanted:
            continue
        if not (moddir / "modules.dep").is_file() or not os.access(vmlinuz, os.R_OK):
            continue
        if _module_path(moddir, "vcan") is None and not _is_builtin(moddir, "vcan"):
            continue
        found.append((ver, vmlinuz, moddir))
    if not found:
        raise VmUnavailable(
            "no kernel in /boot with vcan in /lib/modules/<version> "
            "(run tests/vm/install-deps.sh: it installs linux-image-amd64)"
        )
    found.sort(key=lambda t: _version_key(t[0]))
    return found[-1]


def find_busybox() -> Path:
    for cand in BUSYBOX_CANDIDATES:
        p = Path(cand)
        if p.is_file():
            out = (
                subprocess.run(
                    ["file", "-L", str(p)], capture_output=True, text=True, check=False
                ).stdout
                if shutil.which("file")
                else "static"
            )
            if "static" in out:
                return p
    raise VmUnavailable("no static busybox (run tests/vm/install-deps.sh: busybox-static)")


def unavailable_reason() -> str | None:
    """None if a VM can be booted here, else why not (for pytest skips)."""
    if shutil.which(QEMU) is None:
        return f"{QEMU} not installed (run tests/vm/install-deps.sh)"
    for tool in ("candump", "cansend", "canplayer"):
        if shutil.which(tool) is None:
            return f"{tool} not installed (can-utils; run tests/vm/install-deps.sh)"
    try:
        find_kernel()
        find_busybox()
    except VmUnavailable as exc:
        return str(exc)
    return None


# --------------------------------------------------------------------------- modules


def _read_modules_dep(moddir: Path) -> dict[str, tuple[str, list[str]]]:
    """module name -> (relative path, [dependency relative paths])."""
    deps: dict[str, tuple[str, list[str]]] = {}
    for line in (moddir / "modules.dep").read_text().splitlines():
        if ":" not in line:
            continue
        path, _, rest = line.partition(":")
        deps[_modname(path)] = (path, rest.split())
    return deps


def _modname(path: str) -> str:
    name = Path(path).name
    name = re.sub(r"\.ko(\.(xz|gz|zst))?$", "", name)
    return name.replace("-", "_")


def _module_path(moddir: Path, name: str) -> str | None:
    entry = _read_modules_dep(moddir).get(name.replace("-", "_"))
    return entry[0] if entry else None


def _is_builtin(moddir: Path, name: str) -> bool:
    builtin = moddir / "modules.builtin"
    if not builtin.is_file():
        return False
    return any(
        _modname(line) == name.replace("-", "_") for line in builtin.read_text().splitlines()
    )


def _module_load_order(moddir: Path) -> list[str]:
    """Relative paths of the initramfs modules and their deps, dependencies first."""
    deps = _read_modules_dep(moddir)
    by_path = {path: name for name, (path, _) in deps.items()}
    order: list[str] = []

    def visit(path: str) -> None:
        if path in order:
            return
        for dep in reversed(deps[by_path[path]][1]):
            visit(dep)
        order.append(path)

    for name in INITRAMFS_MODULES:
        entry = deps.get(name)
        if entry is not None:
            visit(entry[0])
    return order


def _module_bytes(path: Path) -> bytes:
    """Uncompressed module (busybox insmod loads plain .ko files only)."""
    data = path.read_bytes()
    if path.suffix == ".xz":
        return lzma.decompress(data)
    if path.suffix == ".gz":
        return gzip.decompress(data)
    if path.suffix == ".zst":
        zstd = shutil.which("zstd")
        if zstd is None:
            raise VmUnavailable(f"{path} is zstd-compressed and zstd is not installed")
        return subprocess.run([zstd, "-dc", str(path)], capture_output=True, check=True).stdout
    return data


# --------------------------------------------------------------------------- initramfs

# /init of the initramfs. Reads the control folder from the kernel command line
# (apest_ctl=PATH, a host path seen through the read-only root share).
INIT_SCRIPT = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
for m in $(cat /modules/order); do
    insmod "/modules/$m" 2>/dev/null || echo "vm-init: insmod $m failed (built in?)"
done
ctl=""; keep=""; mode=script; unit=default.target
for arg in $(cat /proc/cmdline); do
    case "$arg" in
        apest_ctl=*) ctl="${arg#apest_ctl=}" ;;
        apest_keep=*) keep="${arg#apest_keep=}" ;;
        apest_mode=*) mode="${arg#apest_mode=}" ;;
        systemd.unit=*) unit="${arg#systemd.unit=}" ;;
    esac
done
MASKED_GENERATORS="systemd-sysv-generator systemd-gpt-auto-generator systemd-cryptsetup-generator
    systemd-veritysetup-generator systemd-integritysetup-generator
    systemd-hibernate-resume-generator systemd-system-update-generator
    systemd-rc-local-generator systemd-getty-generator postgresql-generator"
fail() { echo "vm-init: $*"; echo "APEST-VM-EXIT 255"; echo o > /proc/sysrq-trigger; sleep 30; }
mkdir -p /lower /rw /newroot
mount -t 9p -o ro,trans=virtio,version=9p2000.L,msize=512000 hostroot /lower \
    || fail "cannot mount the host root"
mount -t tmpfs -o mode=0755,size=60% tmpfs /rw
mkdir -p /rw/upper /rw/work
mount -t overlay overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work /newroot \
    || fail "cannot mount the overlay"
mkdir -p /newroot/vmout
mount -t 9p -o rw,trans=virtio,version=9p2000.L,msize=512000 vmout /newroot/vmout \
    || fail "cannot mount the results share"
[ -n "$ctl" ] && [ -d "/newroot$ctl" ] || fail "control folder '$ctl' not visible"
# Anything the host root has mounted on /run, /tmp is just files here; give the
# guest clean ones (systemd expects /run to be a tmpfs).
mount -t tmpfs -o mode=0755,nosuid,nodev tmpfs /newroot/run
# The host's /tmp is none of the guest's business (and systemd-tmpfiles would
# spend seconds "cleaning" it in the overlay): a fresh tmpfs. A checkout that
# lives under /tmp (CI may clone there) is carried over it, with its control folder.
case "$keep" in
    /tmp/?*) mkdir -p /rw/keep && mount -o bind "/newroot$keep" /rw/keep \
        || fail "cannot keep $keep visible" ;;
    *) keep="" ;;
esac
mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /newroot/tmp
if [ -n "$keep" ]; then
    mkdir -p "/newroot$keep" && mount --move /rw/keep "/newroot$keep" \
        || fail "cannot keep $keep visible"
fi
# Files the caller wants in the guest (unit files among them): into the overlay.
if [ -d "/newroot$ctl/files" ]; then
    cp -a "/newroot$ctl/files/." /newroot/
fi
for d in proc sys dev; do
    mkdir -p "/newroot/$d"
    mount --move "/$d" "/newroot/$d"
done
if [ "$mode" = systemd ]; then
    # The host may be a container: its marker files would make systemd think it
    # is one too (and then it ignores the kernel command line). Hide them in the
    # overlay only.
    rm -f /newroot/.dockerenv /newroot/.containerenv
    # Generators that only matter on real hardware or a full install: each one
    # costs seconds over 9p under TCG. Masked in the overlay only.
    mkdir -p /newroot/etc/systemd/system-generators
    for g in $MASKED_GENERATORS; do
        ln -sf /dev/null "/newroot/etc/systemd/system-generators/$g"
    done
    ln -sf "$unit" /newroot/etc/systemd/system/default.target
    exec switch_root /newroot /lib/systemd/systemd --unit="$unit"
fi
exec switch_root /newroot /bin/sh "$ctl/pid1.sh"
"""

# Run by the guest as PID 1 (no systemd): minimal setup, then the runner.
PID1_SCRIPT = r"""#!/bin/sh
mkdir -p /dev/pts /dev/shm
mount -t devpts devpts /dev/pts 2>/dev/null
mount -t tmpfs tmpfs /dev/shm 2>/dev/null
hostname apest-vm
ip link set lo up 2>/dev/null
/bin/sh "$(dirname "$0")/runner.sh"
sync
echo o > /proc/sysrq-trigger
sleep 60
"""

# Runs the guest script with a sane environment, records its exit status on
# the console and in /vmout/.vm/, and powers off.
RUNNER_TEMPLATE = r"""#!/bin/sh
export PATH={path}
export HOME=/root LANG=C.UTF-8 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
export APEST_VM=1 VM_OUT={out} APEST_REPO={repo} APEST_PYTHON={python}
mkdir -p {out}/.vm
read up _ < /proc/uptime
echo "{mark_start} $up" > /dev/console
cd {repo}
# The script's output goes to a file, not a pipe: background processes it
# leaves behind (candump, a daemon) keep their copy of the fd and must not
# keep the runner waiting. tail copies the file to the console meanwhile.
/bin/bash {ctl}/guest.sh > {out}/.vm/guest.log 2>&1 < /dev/null &
pid=$!
tail -n +1 -f --pid="$pid" {out}/.vm/guest.log > /dev/console 2>&1 &
tailpid=$!
wait "$pid"
rc=$?
wait "$tailpid"
echo "$rc" > {out}/.vm/exit_status
sync
echo "{mark_exit} $rc" > /dev/console
{poweroff}
"""

TARGET_UNIT = f"""[Unit]
Description=apest VM test target
Requires=basic.target
Wants={RUNNER_UNIT}
After=basic.target
AllowIsolate=yes
"""

RUNNER_SERVICE = """[Unit]
Description=apest VM test script
After=basic.target

[Service]
Type=oneshot
ExecStart=/bin/sh {ctl}/runner.sh
StandardOutput=journal+console
StandardError=journal+console
TimeoutStartSec=infinity
"""


def _cpio_newc(entries: list[tuple[str, int, bytes]]) -> bytes:
    """A newc cpio archive of (name, mode, data); directories have empty data."""
    out = bytearray()

    def add(name: str, mode: int, data: bytes, ino: int) -> None:
        namebytes = name.encode() + b"\0"
        fields = [ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(namebytes), 0]
        out.extend(b"070701" + b"".join(b"%08X" % f for f in fields))
        out.extend(namebytes)
        out.extend(b"\0" * (-len(out) % 4))
        out.extend(data)
        out.extend(b"\0" * (-len(out) % 4))

    for ino, (name, mode, data) in enumerate(entries, start=1):
        add(name, mode, data, ino)
    add("TRAILER!!!", 0, b"", 0)
    return bytes(out)


def build_initramfs(version: str, moddir: Path) -> Path:
    """Build (once, cached by content) the busybox initramfs for this kernel."""
    busybox = find_busybox()
    modules = _module_load_order(moddir)
    key = hashlib.sha256()
    key.update(INIT_SCRIPT.encode())
    key.update(version.encode())
    key.update("\n".join(modules).encode())
    st = busybox.stat()
    key.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    target = cache_dir() / f"initramfs-{version}-{key.hexdigest()[:12]}.cpio"
    if target.is_file():
        return target

    dirmode, filemode, exemode = 0o040755, 0o100644, 0o100755
    entries: list[tuple[str, int, bytes]] = [
        (d, dirmode, b"")
        for d in ("bin", "dev", "proc", "sys", "modules", "lower", "rw", "newroot")
    ]
    entries.append(("bin/busybox", exemode, busybox.read_bytes()))
    entries.append(("init", exemode, INIT_SCRIPT.encode()))
    names = []
    for rel in modules:
        name = _modname(rel) + ".ko"
        names.append(name)
        entries.append((f"modules/{name}", filemode, _module_bytes(moddir / rel)))
    entries.append(("modules/order", filemode, ("\n".join(names) + "\n").encode()))
    tmp = target.with_suffix(f".tmp{os.getpid()}")
    tmp.write_bytes(_cpio_newc(entries))
    tmp.replace(target)
    for old in cache_dir().glob("initramfs-*.cpio"):
        if old != target:
            old.unlink(missing_ok=True)
    return target


# --------------------------------------------------------------------------- running


@contextlib.contextmanager
def _vm_lock(wait_s: float) -> Iterator[None]:
    """One VM at a time on this machine (2 shared cores)."""
    with open(cache_dir() / "vm.lock", "w") as fh:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise VmError(f"another VM held {fh.name} for {wait_s:.0f} s") from None
                time.sleep(1)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _venv_bin() -> Path:
    """The bin folder of the environment running the tests (the locked .venv under
    `make test`, a throwaway one under `make test-latest`); else the repo's .venv."""
    if sys.prefix != sys.base_prefix:
        return Path(sys.prefix) / "bin"
    return REPO / ".venv" / "bin"


def _guest_path() -> str:
    py_bin = str(Path(sys.executable).parent)
    venv_bin = str(_venv_bin())
    parts = [
        venv_bin,
        py_bin,
        "/usr/local/sbin",
        "/usr/local/bin",
        "/usr/sbin",
        "/usr/bin",
        "/sbin",
        "/bin",
    ]
    return ":".join(dict.fromkeys(parts))


def _guest_python() -> str:
    venv_py = _venv_bin() / "python"
    return str(venv_py) if venv_py.exists() else sys.executable


def run_in_vm(
    guest_script: str,
    *,
    outdir: Path,
    timeout: float,
    systemd: bool = False,
    units: Mapping[str, str] | None = None,
    files: Mapping[str, str | bytes] | None = None,
    memory_mb: int = 1024,
    echo: bool = False,
) -> VmResult:
    """Boot the VM, run ``guest_script`` with bash in it, power off.

    The script runs as root with cwd at the repo checkout (read-only through the
    overlay, so writes land in guest tmpfs), and these variables: VM_OUT=/vmout
    (``outdir`` on the host, read-write), APEST_REPO, APEST_PYTHON (the repo's
    .venv python). With ``systemd`` True, systemd boots as PID 1 and the script
    runs as a oneshot service once basic.target is reached; ``units`` (file name
    -> content; a name may be ``x.service.d/y.conf`` for a drop-in) are written
    into /etc/systemd/system before boot. ``files`` (absolute guest path ->
    content) are written into the overlay before boot, in either mode. qemu is killed
    after ``timeout`` seconds (boot included).
    """
    reason = unavailable_reason()
    if reason:
        raise VmUnavailable(reason)
    version, vmlinuz, moddir = find_kernel()
    outdir = Path(outdir).resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / ".vm").mkdir(exist_ok=True)
    for stale in ("exit_status", "guest.log"):
        (outdir / ".vm" / stale).unlink(missing_ok=True)

    with _vm_lock(wait_s=max(600.0, timeout * 3)):
        initrd = build_initramfs(version, moddir)
        runs = cache_dir() / "runs"
        runs.mkdir(exist_ok=True)
        ctl = Path(tempfile.mkdtemp(prefix="run-", dir=runs))
        try:
            return _boot(
                guest_script,
                ctl=ctl,
                outdir=outdir,
                timeout=timeout,
                systemd=systemd,
                units=units or {},
                files=files or {},
                vmlinuz=vmlinuz,
                initrd=initrd,
                memory_mb=memory_mb,
                echo=echo,
            )
        finally:
            shutil.rmtree(ctl, ignore_errors=True)


def _boot(
    guest_script: str,
    *,
    ctl: Path,
    outdir: Path,
    timeout: float,
    systemd: bool,
    units: Mapping[str, str],
    files: Mapping[str, str | bytes],
    vmlinuz: Path,
    initrd: Path,
    memory_mb: int,
    echo: bool,
) -> VmResult:
    if re.search(r"\s", str(ctl) + str(outdir)):
        raise VmError("paths with whitespace are not supported")
    poweroff = "sync; echo o > /proc/sysrq-trigger; sleep 60" if systemd else ""
    (ctl / "guest.sh").write_text(guest_script)
    (ctl / "pid1.sh").write_text(PID1_SCRIPT)
    (ctl / "runner.sh").write_text(
        RUNNER_TEMPLATE.format(
            path=_guest_path(),
            out=GUEST_OUT,
            repo=shlex.quote(str(REPO)),
            python=shlex.quote(_guest_python()),
            ctl=ctl,
            mark_start=MARK_START,
            mark_exit=MARK_EXIT,
            poweroff=poweroff,
        )
    )
    if units and not systemd:
        raise VmError("units need systemd=True")
    all_files: dict[str, str | bytes] = dict(files)
    if systemd:
        all_files[f"/etc/systemd/system/{TEST_TARGET}"] = TARGET_UNIT
        all_files[f"/etc/systemd/system/{RUNNER_UNIT}"] = RUNNER_SERVICE.format(ctl=ctl)
        for name, text in units.items():
            all_files[f"/etc/systemd/system/{name}"] = text
    for guest_path, content in all_files.items():
        rel = Path(guest_path)
        if not rel.is_absolute() or ".." in rel.parts:
            raise VmError(f"guest path {guest_path!r} must be absolute, without '..'")
        host = ctl / "files" / rel.relative_to("/")
        host.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            host.write_bytes(content)
        else:
            host.write_text(content)

    append = ["console=ttyS0", "quiet", "panic=-1", f"apest_ctl={ctl}", f"apest_keep={REPO}"]
    if systemd:
        append += [
            "apest_mode=systemd",
            f"systemd.unit={TEST_TARGET}",
            "systemd.show_status=0",
            "systemd.log_target=console",
            "systemd.firstboot=0",
        ]
    cmd = [
        QEMU,
        "-accel",
        "tcg",
        "-cpu",
        "max",
        "-m",
        str(memory_mb),
        "-smp",
        "2",
        "-nographic",
        "-no-reboot",
        "-net",
        "none",
        "-kernel",
        str(vmlinuz),
        "-initrd",
        str(initrd),
        "-append",
        " ".join(append),
        "-fsdev",
        "local,id=fs0,path=/,security_model=none,readonly=on,multidevs=remap",
        "-device",
        "virtio-9p-pci,fsdev=fs0,mount_tag=hostroot",
        "-fsdev",
        f"local,id=fs1,path={outdir},security_model=none",
        "-device",
        "virtio-9p-pci,fsdev=fs1,mount_tag=vmout",
    ]
    console_path = outdir / ".vm" / "console.log"
    start = time.monotonic()
    timed_out = False
    with open(console_path, "wb") as console_fh:
        sink = None if echo else console_fh
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if echo else sink,
            stderr=subprocess.STDOUT,
        )
        try:
            if echo:
                assert proc.stdout is not None
                deadline = start + timeout
                os.set_blocking(proc.stdout.fileno(), False)
                while proc.poll() is None and time.monotonic() < deadline:
                    chunk = proc.stdout.read()
                    if chunk:
                        console_fh.write(chunk)
                        sys.stdout.buffer.write(chunk)
                        sys.stdout.flush()
                    time.sleep(0.2)
                rest = proc.stdout.read() or b""
                console_fh.write(rest)
                sys.stdout.buffer.write(rest)
            try:
                proc.wait(timeout=max(0.0, timeout - (time.monotonic() - start)))
            except subprocess.TimeoutExpired:
                timed_out = True
                proc.kill()
                proc.wait()
            if proc.poll() is None:  # echo loop hit the deadline
                timed_out = True
                proc.kill()
                proc.wait()
        except BaseException:  # interrupted (Ctrl-C, pytest timeout): leave no qemu behind
            proc.kill()
            proc.wait()
            raise
    duration = time.monotonic() - start
    console = console_path.read_bytes().decode(errors="replace").replace("\r\n", "\n")

    returncode: int | None = None
    exits = re.findall(rf"{MARK_EXIT} (\d+)\s*$", console, re.M)
    if exits:
        returncode = int(exits[-1])
    else:
        status = outdir / ".vm" / "exit_status"
        if status.is_file() and status.read_text().strip().isdigit():
            returncode = int(status.read_text().strip())
    boot_s = None
    m = re.search(rf"{MARK_START} ([\d.]+)", console)
    if m:
        boot_s = float(m.group(1))
    guest_log = outdir / ".vm" / "guest.log"
    output = guest_log.read_text(errors="replace") if guest_log.is_file() else ""
    return VmResult(
        returncode=returncode,
        console=console,
        output=output,
        outdir=outdir,
        timed_out=timed_out,
        duration_s=duration,
        boot_s=boot_s,
        qemu_cmd=cmd,
    )


# --------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--script", type=Path, required=True, help="bash script to run in the guest")
    ap.add_argument(
        "--outdir",
        type=Path,
        default=None,
        help="host folder shared read-write at /vmout (default: a new temp folder)",
    )
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds before qemu is killed")
    ap.add_argument("--systemd", action="store_true", help="boot systemd as PID 1")
    ap.add_argument(
        "--unit",
        type=Path,
        action="append",
        default=[],
        help="unit file to install into /etc/systemd/system (implies --systemd)",
    )
    ap.add_argument("--quiet", action="store_true", help="do not stream the console")
    args = ap.parse_args(argv)
    outdir = args.outdir or Path(tempfile.mkdtemp(prefix="apest-vm-"))
    units = {p.name: p.read_text() for p in args.unit}
    try:
        res = run_in_vm(
            args.script.read_text(),
            outdir=outdir,
            timeout=args.timeout,
            systemd=args.systemd or bool(units),
            units=units,
            echo=not args.quiet,
        )
    except VmUnavailable as exc:
        print(f"vm-run: {exc}", file=sys.stderr)
        return 2
    if args.quiet:
        sys.stdout.write(res.output)
    boot = f"{res.boot_s:.1f} s" if res.boot_s is not None else "n/a"
    print(
        f"\nvm-run: exit {res.returncode} timed_out={res.timed_out} "
        f"wall {res.duration_s:.1f} s, guest boot {boot}, outdir {res.outdir}",
        file=sys.stderr,
    )
    if res.timed_out:
        return 124
    return res.returncode if res.returncode is not None else 1


if __name__ == "__main__":
    sys.exit(main())
