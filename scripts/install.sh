#!/bin/sh
# apest's offline installer. Run it as root on the vehicle computer, from the unpacked
# bundle (`make bundle` builds it; docs/daemon.md, Install):
#
#   ./install.sh [--python PATH] [--channel NAME]   install, or upgrade: run it again
#   ./install.sh --uninstall                         remove it all but the learned state
#
# It needs no network and no pip: /opt/apest is a venv of the target's python3, and the
# bundle's own pip installs the bundle's wheels into it (--no-index --require-hashes).
# It installs /etc/systemd/system/apest.service, /etc/apest/apest.toml and apest.env
# (both kept if present) and the docs in /opt/apest/share/doc/apest (the unit's
# Documentation=). The learned state in /var/lib/apest is never touched.
#
# Exit codes: 0 done; 1 refused or failed (one line says why; an upgrade that fails
# puts the previous install back); 2 a bad option.
set -eu
umask 022

usage() {
    cat <<'EOF'
usage: install.sh [--python PATH] [--channel NAME] [--root DIR]
       install.sh --uninstall [--root DIR]

Installs apest from this bundle alone (no network) into /opt/apest, with its systemd
unit, /etc/apest/apest.toml and /etc/apest/apest.env (both kept if present) and its
documentation in /opt/apest/share/doc/apest. Run it again to upgrade: the learned state
(/var/lib/apest) is kept and the next start restores it; a running apest is stopped
for the upgrade and started again.

  --python PATH   the Python to run apest with (default: python3 on PATH)
  --channel NAME  the CAN interface written into a new /etc/apest/apest.env (default can0)
  --uninstall     remove /opt/apest, the unit, the docs and the configuration files this
                  script wrote and nobody changed since; the learned state stays
  --root DIR      install under DIR instead of / (tests and staging: no systemctl, and
                  the venv then only runs from DIR)
EOF
}

say() { printf '%s\n' "$*"; }
fail() { printf 'install.sh: %s\n' "$*" >&2; exit 1; }

ROOT=""
PYTHON=python3
CHANNEL=""
MODE=install
while [ $# -gt 0 ]; do
    case "$1" in
        --python) [ $# -ge 2 ] || { usage >&2; exit 2; }; PYTHON=$2; shift 2 ;;
        --python=*) PYTHON=${1#--python=}; shift ;;
        --channel) [ $# -ge 2 ] || { usage >&2; exit 2; }; CHANNEL=$2; shift 2 ;;
        --channel=*) CHANNEL=${1#--channel=}; shift ;;
        --root) [ $# -ge 2 ] || { usage >&2; exit 2; }; ROOT=${2%/}; shift 2 ;;
        --root=*) ROOT=${1#--root=}; ROOT=${ROOT%/}; shift ;;
        --uninstall) MODE=uninstall; shift ;;
        -h|--help) usage; exit 0 ;;
        *) printf 'install.sh: unknown option %s\n' "$1" >&2; usage >&2; exit 2 ;;
    esac
done
case "$CHANNEL" in
    *[!A-Za-z0-9_.-]*) printf 'install.sh: --channel %s: not an interface name\n' "$CHANNEL" >&2
        exit 2 ;;
esac
if [ -n "$ROOT" ]; then
    mkdir -p "$ROOT" && ROOT=$(cd "$ROOT" && pwd -P)
fi

BUNDLE=$(cd "$(dirname "$0")" && pwd -P)
PREFIX=/opt/apest
UNIT=/etc/systemd/system/apest.service
CONF=/etc/apest
DOCS=$PREFIX/share/doc/apest
OURS=$PREFIX/share/apest        # bundle.info, install.sh, and the hashes of what we wrote
STATE=/var/lib/apest            # the unit's StateDirectory (DynamicUser: /var/lib/private/apest)

# systemctl only on the running system, and only where systemd is PID 1
systemd_up() { [ -z "$ROOT" ] && [ -d /run/systemd/system ] && command -v systemctl >/dev/null; }

if [ -z "$ROOT" ] && [ "$(id -u)" != 0 ]; then
    fail "run me as root (sudo $0): I install into /opt/apest, /etc and the systemd units"
fi

# sha256 of a file, by whichever tool this system has
hash_of() {
    if command -v sha256sum >/dev/null; then
        sha256sum "$1" | cut -d' ' -f1
    else
        "${HASH_PY:-$PYTHON}" -c 'import hashlib, sys
print(hashlib.sha256(open(sys.argv[1], "rb").read()).hexdigest())' "$1"
    fi
}

state_note() {
    if [ -e "$ROOT/var/lib/private/apest" ] || [ -e "$ROOT$STATE" ]; then
        say "The learned state is kept in $STATE (with DynamicUser=yes its files are in"
        say "/var/lib/private/apest): the next install restores it at start. To remove it too:"
        say "  rm -rf /var/lib/private/apest /var/lib/apest"
    else
        say "No learned state found in $STATE."
    fi
}

# ------------------------------------------------------------------------- uninstall

if [ "$MODE" = uninstall ]; then
    if [ -x "$ROOT$PREFIX/bin/python" ]; then HASH_PY=$ROOT$PREFIX/bin/python; fi
    removed=""
    if systemd_up; then
        systemctl disable --now apest.service >/dev/null 2>&1 || true
    else
        for link in "$ROOT"/etc/systemd/system/*.wants/apest.service; do
            if [ -L "$link" ]; then rm -f "$link"; fi
        done
    fi
    if [ -e "$ROOT$UNIT" ]; then
        rm -f "$ROOT$UNIT"
        removed="$removed $UNIT"
    fi
    if systemd_up; then systemctl daemon-reload; fi
    for f in "$CONF/apest.toml" "$CONF/apest.env"; do
        [ -e "$ROOT$f" ] || continue
        recorded=""
        if [ -f "$ROOT$OURS/written" ]; then
            recorded=$(awk -v f="$f" '$2 == f { print $1 }' "$ROOT$OURS/written")
        fi
        if [ -z "$recorded" ]; then
            say "kept $f: install.sh did not write it (remove it by hand if unwanted)"
        elif [ "$recorded" = "$(hash_of "$ROOT$f")" ]; then
            rm -f "$ROOT$f"
            removed="$removed $f"
        else
            say "kept $f: changed since install.sh wrote it (remove it by hand if unwanted)"
        fi
    done
    rmdir "$ROOT$CONF" 2>/dev/null || true
    # the DBC layout cache (CacheDirectory=apest): only ever a shortcut, rebuilt at start
    for d in /var/cache/private/apest /var/cache/apest; do
        if [ -e "$ROOT$d" ] || [ -L "$ROOT$d" ]; then
            rm -rf "$ROOT$d"
            removed="$removed $d"
        fi
    done
    if [ -d "$ROOT/etc/systemd/system/apest.service.d" ]; then
        say "kept the drop-ins in /etc/systemd/system/apest.service.d (not install.sh's)"
    fi
    if [ -e "$ROOT$PREFIX" ]; then
        rm -rf "$ROOT$PREFIX" "$ROOT$PREFIX.old"
        removed="$removed $PREFIX"
    fi
    if [ -n "$removed" ]; then
        say "apest uninstalled; removed:$removed"
    else
        say "apest is not installed: nothing to remove."
    fi
    state_note
    exit 0
fi

# ------------------------------------------------------------------------- install

[ -f "$BUNDLE/bundle.info" ] && [ -d "$BUNDLE/wheels" ] \
    || fail "$BUNDLE is not an apest bundle (no bundle.info, no wheels/): only --uninstall works here"
# shellcheck source=/dev/null
. "$BUNDLE/bundle.info"
started=$(date +%s)

machine=$(uname -m)
if [ "$machine" = arm64 ]; then machine=aarch64; fi
if [ "$machine" != "$BUNDLE_ARCH" ]; then
    fail "this bundle is for $BUNDLE_ARCH and this machine is $machine: use apest-$APEST_VERSION-linux-$machine.tar.gz"
fi

# Python: one of the bundle's versions, a C library its wheels run on, the venv module
supported=$(say "$BUNDLE_PYTHONS" | sed 's/ /, /g')
others=""
for v in $BUNDLE_PYTHONS; do
    p=$(command -v "python$v" 2>/dev/null || true)
    if [ -n "$p" ]; then others="$others $p"; fi
done
hint="install one (Debian 12 has 3.11: apt-get install python3) or name it: --python PATH"
if [ -n "$others" ]; then hint="found here:$others; name one: --python PATH"; fi
command -v "$PYTHON" >/dev/null 2>&1 || fail "no $PYTHON: apest needs Python $supported; $hint"
# one start of it for every question (each start costs seconds on a small computer)
probe=$("$PYTHON" -c 'import os, platform, sys
try:
    import venv
    has_venv = "venv"
except ImportError:
    has_venv = "-"
try:
    libc = os.confstr("CS_GNU_LIBC_VERSION") or "-"
except (AttributeError, ValueError, OSError):
    libc = "-"
print("%d.%d|%s|%s|%s|%s" % (sys.version_info[0], sys.version_info[1],
    platform.python_version(), libc, has_venv, os.path.realpath(sys.executable)))' 2>/dev/null) \
    || fail "$PYTHON does not run: apest needs Python $supported; $hint"
IFS='|' read -r pyver pyfull libc has_venv pyexe <<EOF
$probe
EOF
# older A.B C.D: whether version A.B comes before C.D
older() {
    [ "${1%%.*}" -lt "${2%%.*}" ] || { [ "${1%%.*}" -eq "${2%%.*}" ] && [ "${1#*.}" -lt "${2#*.}" ]; }
}
case " $BUNDLE_PYTHONS " in
    *" $pyver "*) ;;
    *)
        oldest=${BUNDLE_PYTHONS%% *}
        if older "$pyver" "$oldest"; then
            fail "$PYTHON is Python $pyver, too old: apest needs Python $oldest or newer (this bundle has wheels for $supported); $hint"
        fi
        fail "$PYTHON is Python $pyver: this bundle has wheels for Python $supported only (build one for $pyver: make bundle, scripts/bundle.py --python $pyver); $hint"
        ;;
esac
case "$libc" in
    "glibc "*) ;;
    *) fail "this system's C library is not glibc: the bundle's wheels are manylinux (glibc $BUNDLE_GLIBC or newer)" ;;
esac
glibc=${libc#glibc }
glibc_minor=${glibc#*.}
if older "${glibc%%.*}.${glibc_minor%%.*}" "$BUNDLE_GLIBC"; then
    fail "this system has $libc: the bundle's wheels need glibc $BUNDLE_GLIBC or newer"
fi
[ "$has_venv" = venv ] \
    || fail "$PYTHON has no venv module: install it (Debian: python3-venv; Yocto: python3-venv)"
case "$pyexe" in
    /root/*|/home/*)
        if [ -z "$ROOT" ]; then
            fail "$PYTHON is $pyexe: the unit's ProtectHome=yes hides /root and /home from apest; use a system Python (--python /usr/bin/python3)"
        fi ;;
esac

# every file of the bundle as it was built (a copy on a USB stick can be damaged)
"$PYTHON" - "$BUNDLE" <<'EOF' || fail "the bundle is damaged (SHA256SUMS): copy it again"
import hashlib, pathlib, sys
root = pathlib.Path(sys.argv[1])
bad = []
for line in (root / "SHA256SUMS").read_text().splitlines():
    digest, name = line.split(None, 1)
    path = root / name
    if not path.is_file() or hashlib.sha256(path.read_bytes()).hexdigest() != digest:
        bad.append(name)
if bad:
    print("install.sh: damaged or missing: " + ", ".join(bad), file=sys.stderr)
    sys.exit(1)
EOF

# An upgrade: stop a running apest (it saves its state on the way out), keep the old
# install aside until the new one works (a run that died midway left it in .old)
if [ -e "$ROOT$PREFIX.old" ]; then
    if [ -e "$ROOT$PREFIX" ]; then rm -rf "$ROOT$PREFIX.old"; else mv "$ROOT$PREFIX.old" "$ROOT$PREFIX"; fi
fi
if [ -e "$ROOT$PREFIX" ] && [ ! -f "$ROOT$OURS/bundle.info" ]; then
    fail "$PREFIX exists and is not an apest install (no $OURS/bundle.info): move it away first"
fi
was_active=0
if systemd_up && systemctl is-active --quiet apest.service; then
    say "stopping apest for the upgrade (it saves its learned state)"
    systemctl stop apest.service
    was_active=1
fi
old=""
if [ -e "$ROOT$PREFIX" ]; then
    mv "$ROOT$PREFIX" "$ROOT$PREFIX.old"
    old=$ROOT$PREFIX.old
fi
committed=0
rollback() {
    [ "$committed" = 1 ] && return
    rm -rf "$ROOT$PREFIX"
    if [ -n "$old" ]; then
        mv "$old" "$ROOT$PREFIX"
        say "install.sh: failed; the previous install is back in $PREFIX" >&2
    fi
    if [ "$was_active" = 1 ]; then systemctl start apest.service || true; fi
}
trap rollback EXIT

say "installing apest $APEST_VERSION into $PREFIX (Python $pyfull, $BUNDLE_ARCH)"
mkdir -p "$(dirname "$ROOT$PREFIX")"
"$PYTHON" -m venv --without-pip "$ROOT$PREFIX"
"$ROOT$PREFIX/bin/python" "$BUNDLE/$BUNDLE_PIP/pip" --isolated --disable-pip-version-check \
    --no-cache-dir install --no-index --find-links "$BUNDLE/wheels" --require-hashes \
    --only-binary=:all: --no-warn-script-location --no-compile --quiet -r "$BUNDLE/requirements.txt"
# the bytecode now, once (under the unit's ProtectSystem=strict apest cannot write it),
# and not of the packages' own test suites, which apest never imports
"$ROOT$PREFIX/bin/python" -m compileall -q -x '/tests?/' "$ROOT$PREFIX/lib" >/dev/null \
    || say "note: some files did not compile to bytecode; they compile when imported"
HASH_PY=$ROOT$PREFIX/bin/python
got=$("$ROOT$PREFIX/bin/apest" --version)
[ "$got" = "apest $APEST_VERSION" ] || fail "the new $PREFIX/bin/apest says '$got'"
data=$("$ROOT$PREFIX/bin/python" -c 'import os, apest; print(os.path.join(os.path.dirname(apest.__file__), "data"))')

mkdir -p "$ROOT$DOCS" "$ROOT$OURS"
cp "$data"/docs/*.md "$ROOT$DOCS/"
cp "$BUNDLE/bundle.info" "$BUNDLE/install.sh" "$ROOT$OURS/"
mkdir -p "$(dirname "$ROOT$UNIT")"
cp "$data/systemd/apest.service" "$ROOT$UNIT.tmp$$"
mv "$ROOT$UNIT.tmp$$" "$ROOT$UNIT"
for doc in $(sed -n 's/^Documentation=//p' "$ROOT$UNIT"); do
    case "$doc" in
        file://*) [ -f "$ROOT${doc#file://}" ] || fail "the unit's Documentation= names ${doc#file://}, which is not installed" ;;
    esac
done

# the configuration: written if absent, else kept; what we wrote is recorded (by hash)
# so that --uninstall removes it unless someone changed it since
mkdir -p "$ROOT$CONF"
: > "$ROOT$OURS/written"
previous() {
    if [ -n "$old" ] && [ -f "$old/share/apest/written" ]; then
        awk -v f="$1" '$2 == f { print $1 }' "$old/share/apest/written"
    fi
}
config_note=""
env_note=""
if [ -e "$ROOT$CONF/apest.toml" ]; then
    config_note="kept"
else
    cat > "$ROOT$CONF/apest.toml" <<EOF
# apest's configuration (/opt/apest/share/doc/apest/configuration.md). Empty: the
# built-in defaults, the CAN layout of interface.md. \`systemctl reload apest\` applies
# what can change while it runs (daemon.md, SIGHUP); the rest needs a restart.
EOF
    config_note="written: the built-in defaults"
fi
if [ -e "$ROOT$CONF/apest.env" ]; then
    env_note="kept"
    if [ -n "$CHANNEL" ]; then
        say "note: $CONF/apest.env exists and is kept: --channel $CHANNEL is not applied"
    fi
else
    cat > "$ROOT$CONF/apest.env" <<EOF
# The CAN interface apest listens on and publishes to (apest.service reads this file).
APEST_CHANNEL=${CHANNEL:-can0}
EOF
    env_note="written"
fi
for f in "$CONF/apest.toml" "$CONF/apest.env"; do
    case "$f" in
        */apest.toml) note=$config_note ;;
        *) note=$env_note ;;
    esac
    if [ "$note" != kept ]; then
        say "$(hash_of "$ROOT$f") $f" >> "$ROOT$OURS/written"
    else
        was=$(previous "$f")  # what an earlier install wrote, changed since or not
        if [ -n "$was" ]; then say "$was $f" >> "$ROOT$OURS/written"; fi
    fi
done
channel=$(sed -n 's/^APEST_CHANNEL=//p' "$ROOT$CONF/apest.env" | tail -n 1)

if systemd_up; then systemctl daemon-reload; fi
committed=1
trap - EXIT
if [ -n "$old" ]; then rm -rf "$old"; fi

elapsed=$(( $(date +%s) - started ))
say "apest $APEST_VERSION installed in $PREFIX in ${elapsed} s (Python $pyfull)"
say "  unit            $UNIT"
say "  configuration   $CONF/apest.toml ($config_note)"
say "  CAN interface   $CONF/apest.env ($env_note): APEST_CHANNEL=${channel:-can0}"
say "  documentation   $DOCS/daemon.md"
if [ -e "$ROOT/var/lib/private/apest" ] || [ -e "$ROOT$STATE" ]; then
    say "  learned state   $STATE (kept: restored at the next start)"
else
    say "  learned state   $STATE (none yet)"
fi
say "  decode frames   $PREFIX/bin/apest dbc --out apest-out.dbc"
if [ "$was_active" = 1 ]; then
    systemctl start apest.service
    say "apest was running: started again with $APEST_VERSION (systemctl status apest)"
else
    say "Next step: systemctl enable --now apest"
fi
