# The fault rows on a real vcan under systemd (tests/vm/test_vm_faults.py).
#
# One systemd boot runs every row in turn against the installed apest.service. Each row
# is a function row_NAME run in a subshell with `set -e`; its files go to $out/NAME/,
# its exit status and monotonic start/end (the journal's clock) to $out/sections.txt.
# A failing row does not stop the next one. The host asserts on each row's files, on
# the journal (JSON, $out/journal.json) and on candump of apest's output.
# The placeholders (capitals between at signs) are filled in by the test.
set -uo pipefail
out=$VM_OUT
svc=apest.service
SD=@STATE_DIR@
CAPTURE_FILTER='vcan0,18FF2000:1FFFF000'
rm -f "$out/sections.txt"

mono() { local up _; read -r up _ < /proc/uptime; echo "$up"; }
# wait_until SECONDS COMMAND...: poll COMMAND every 0.25 s, fail after SECONDS (of the
# monotonic clock: the clock_step row sets the wall clock)
wait_until() {
    local end up _; read -r up _ < /proc/uptime; end=$(( ${up%.*} + $1 )); shift
    until "$@"; do
        read -r up _ < /proc/uptime
        [ "${up%.*}" -lt "$end" ] || return 1
        sleep 0.25
    done
}
mainpid() { systemctl show -p MainPID --value "$svc"; }
nrestarts() { systemctl show -p NRestarts --value "$svc"; }
usr1() { systemctl kill -s USR1 --kill-whom=main "$svc"; }
# a health report: the count of 'health' lines goes up by one
health_lines() { journalctl -u "$svc" -o cat --no-pager 2>/dev/null | grep -c '"event": "health"' || true; }
health_grew() { [ "$(health_lines)" -gt "$1" ]; }
health_now() {
    local n; n=$(health_lines); usr1
    wait_until 90 health_grew "$n"
}
status_text() { systemctl show -p StatusText --value "$svc"; }
# how many times apest logged EVENT; wait until that count passes N
event_count() { journalctl -u "$svc" -o cat --no-pager 2>/dev/null | grep -c "\"event\": \"$1\"" || true; }
event_above() { [ "$(event_count "$1")" -gt "$2" ]; }

# The vehicle rolling at 50 km/h, nothing braked: the four inputs at 20 Hz (not the
# contract's 100 Hz: under emulation on a busy host the guest cannot take 400 python
# receives a second besides the rest; 20 Hz keeps them fresh, stale_after_s = 0.5) with
# constant values. Each input is one cangen, started again while the flag file is
# there, so that a bus fault that makes it exit does not end the feed.
FEED_FRAMES="18FF100B:0032003200320032 18FF110B:0000000000000000 18FF120B:000000FCFFFFFFFF 18FF130B:000000000000FFFF"
# (pid files, not shell variables: each row runs in a subshell of its own)
feed_start() {
    touch /run/feed.on
    local f
    for f in $FEED_FRAMES; do
        ( while [ -e /run/feed.on ]; do
              cangen vcan0 -e -g 50 -I "${f%%:*}" -L 8 -D "${f##*:}" > /dev/null 2>&1 &
              echo $! > "/run/feed-${f%%:*}.pid"
              wait $! || sleep 0.2
          done ) &
        echo $! > "/run/feedloop-${f%%:*}.pid"
    done
}
feed_stop() {
    rm -f /run/feed.on
    local f i alive
    for i in $(seq 1 50); do
        alive=0
        for f in $FEED_FRAMES; do
            kill -0 "$(cat "/run/feedloop-${f%%:*}.pid" 2>/dev/null)" 2>/dev/null && alive=1
        done
        [ "$alive" = 1 ] || break
        for f in $FEED_FRAMES; do
            kill "$(cat "/run/feed-${f%%:*}.pid" 2>/dev/null)" 2>/dev/null || true
        done
        sleep 0.1
    done
}

# capture apest's output ids (and nothing else: the flood would swamp the capture) into
# guest tmpfs; candump is started again if it ends (its interface went down or away);
# cap_stop copies the capture to the row's folder
cap_start() {
    local name=$1
    touch /run/cap.on
    ( while [ -e /run/cap.on ]; do
          candump -L -r 4194304 "$CAPTURE_FILTER" >> "/run/cap-$name.log" 2>/dev/null &
          echo $! > /run/cap.pid
          wait $! || true
          [ -e /run/cap.on ] && sleep 0.2
      done ) &
    echo $! > /run/caploop.pid
    wait_until 10 test -s /run/cap.pid
}
cap_stop() {
    local name=$1 i
    rm -f /run/cap.on
    for i in $(seq 1 50); do
        kill -0 "$(cat /run/caploop.pid)" 2>/dev/null || break
        kill -INT "$(cat /run/cap.pid 2>/dev/null)" 2>/dev/null || true
        sleep 0.1
    done
    rm -f /run/cap.pid
    cp "/run/cap-$name.log" "$out/$name/candump.log"
}
# wait until apest has published N more frames into the row's capture
frames_in() { wc -l < "/run/cap-$1.log"; }
frames_reach() { [ "$(frames_in "$1")" -ge "$2" ]; }
more_frames() { local have; have=$(frames_in "$1"); wait_until 180 frames_reach "$1" $((have + $2)); }
mark() { echo "$2 $(mono) $(date +%s.%N)" >> "$out/$1/marks.txt"; }
record_unit() {
    local name=$1
    mainpid > "$out/$name/mainpid.txt"
    nrestarts > "$out/$name/nrestarts.txt"
    systemctl is-active "$svc" > "$out/$name/active.txt" || true
    status_text > "$out/$name/status.txt"
}

section() {
    local name=$1 t0 rc
    mkdir -p "$out/$name"
    t0=$(mono)
    echo "=== row $name at $t0"
    ( set -ex; "row_$name" ) > "$out/$name/script.log" 2>&1
    rc=$?
    echo "$name $rc $t0 $(mono)" >> "$out/sections.txt"
    echo "=== row $name: exit $rc"
}

# --------------------------------------------------------------------------- set-up

setup() {
    chmod a+rx /root   # guest overlay only: the service's dynamic user runs the dev python
    modprobe vcan
    ip link add dev vcan0 type vcan
    ip link set up vcan0
    # the unit's StateDirectory on a tiny tmpfs of its own (the "state directory full"
    # row fills it), seeded with a learned state
    mkdir -p -m 0700 /var/lib/private
    mkdir -p "$SD"
    mount -t tmpfs -o size=256k,mode=0750 tmpfs "$SD"
    cp "$out/seed-state.json" "$SD/state.json"
    systemctl start "$svc"
    systemctl is-active "$svc"
    mkdir -p "$out/setup"
    cap_start setup
    feed_start
    wait_until 400 grep -qE ' 18FF2080#' /run/cap-setup.log
    more_frames setup 40
    # the STATUS= line (every 5 s) says the wheels are valid once the feed is in
    wait_until 120 sh -c "systemctl show -p StatusText --value $svc | grep -q 'FL valid'"
    cap_stop setup
    record_unit setup
    systemctl status "$svc" --no-pager -n 0 > "$out/setup/systemctl-status.txt" || true
}

# --------------------------------------------------------------------------- the rows

row_link_down() {
    cap_start link_down
    more_frames link_down 20
    record_unit link_down
    n=$(event_count bus_recovered)
    mark link_down down
    ip link set vcan0 down
    sleep 5
    ip link set vcan0 up
    mark link_down up
    sleep 1
    systemctl is-active "$svc"
    # publishing resumes (within the backoff's ceiling) and the outage is logged as over
    more_frames link_down 40
    wait_until 120 event_above bus_recovered "$n"
    sleep 1
    cap_stop link_down
    mainpid > "$out/link_down/mainpid-after.txt"
}

row_iface_deleted() {
    cap_start iface_deleted
    more_frames iface_deleted 20
    record_unit iface_deleted
    n=$(event_count bus_recovered)
    mark iface_deleted deleted
    ip link del vcan0
    sleep 3
    ip link add dev vcan0 type vcan
    ip link set up vcan0
    mark iface_deleted recreated
    more_frames iface_deleted 40
    wait_until 120 event_above bus_recovered "$n"
    sleep 1
    cap_stop iface_deleted
    mainpid > "$out/iface_deleted/mainpid-after.txt"
}

row_flood() {
    cap_start flood
    more_frames flood 20
    record_unit flood
    # a baseline: the tick times of this emulated guest without the flood
    health_now
    mark flood baseline
    sleep 20
    ip -s link show vcan0 > "$out/flood/link-before.txt"
    health_now
    mark flood start
    # random ids (11- and 29-bit), random lengths, random data, FD and RTR mixed, at a
    # CAN bus's full rate: a frame every 0.25 ms, about 4000 a second, what 500 kbit/s
    # carries (vcan has no bit rate: unpaced, cangen sends ten times more than any CAN
    # bus can); niced, as on a vehicle the flood comes from another node, not from a
    # process on apest's CPU. Plus short frames on the wheel-speed id and FD frames on
    # the pressure id, which do pass apest's filters
    timeout 60 nice -n 19 cangen vcan0 -g 0.25 -m -I r -L r -D r -i &
    f1=$!
    timeout 60 cangen vcan0 -g 2 -e -I 18FF100B -L 3 -D r -i &
    f2=$!
    timeout 60 cangen vcan0 -g 20 -e -f -I 18FF110B -L 12 -D r -i &
    f3=$!
    wait $f1 $f2 $f3 || true
    mark flood end
    health_now
    ip -s link show vcan0 > "$out/flood/link-after.txt"
    more_frames flood 20
    cap_stop flood
    mainpid > "$out/flood/mainpid-after.txt"
}

row_enobufs() {
    feed_stop   # the feed would be throttled too: this row is about apest's sends
    cap_start enobufs
    more_frames enobufs 20
    record_unit enobufs
    grep VmRSS "/proc/$(mainpid)/status" > "$out/enobufs/rss-before.txt"
    modprobe sch_tbf
    # a bus slower than apest's output (2 kbit/s: about 15 of its 41 frames a second)
    # with a short queue: the kernel refuses the rest with ENOBUFS, as a real CAN
    # controller's queue does when nobody acknowledges its frames
    mark enobufs enobufs
    tc qdisc add dev vcan0 root tbf rate 2kbit burst 200 limit 200
    sleep 8
    tc -s qdisc show dev vcan0 > "$out/enobufs/qdisc-enobufs.txt"
    n=$(event_count bus_recovered)
    tc qdisc del dev vcan0 root
    mark enobufs clear1
    wait_until 120 event_above bus_recovered "$n"   # 10 s of sending without a fault
    # a slower bus with a long queue: the socket's send buffer (about 600 frames)
    # fills instead, and python-can's non-blocking send says so
    mark enobufs sndbuf
    tc qdisc add dev vcan0 root tbf rate 1kbit burst 200 limit 10000000
    sleep 25
    tc -s qdisc show dev vcan0 > "$out/enobufs/qdisc-sndbuf.txt"
    health_now
    grep VmRSS "/proc/$(mainpid)/status" > "$out/enobufs/rss-after.txt"
    n=$(event_count bus_recovered)
    tc qdisc del dev vcan0 root
    mark enobufs clear2
    more_frames enobufs 40
    wait_until 120 event_above bus_recovered "$n"
    cap_stop enobufs
    mainpid > "$out/enobufs/mainpid-after.txt"
    feed_start
}

row_bad_frames() {
    cap_start bad_frames
    more_frames bad_frames 20
    record_unit bad_frames
    health_now
    mark bad_frames start
    for i in $(seq 1 @N_BAD@); do
        cansend vcan0 20000004#0000000000000000     # an error frame (controller problem)
        cansend vcan0 18FF100B#0032                 # wheel speeds, 2 bytes instead of 8
        cansend vcan0 18FF110B##1FFFFFFFFFFFFFFFFFFFFFFFF   # FD frame (12 bytes) on the pressures
        cansend vcan0 18FF110B#R                    # a remote frame on the pressures
        cansend vcan0 10B#FFFFFFFFFFFFFFFF          # 11-bit 0x10B ...
        cansend vcan0 0000010B#FFFFFFFFFFFFFFFF     # ... and 29-bit 0x10B: neither is an input
        cansend vcan0 18FF110A#FFFFFFFFFFFFFFFF     # the pressures' PGN from another source
    done
    mark bad_frames end
    health_now
    # long enough for a 1 Hz status frame stamped 1.5 s after the end (about 3 s of
    # the 40 estimate frames a second; a fast host got here in 0.5 s with 20)
    more_frames bad_frames 120
    cap_stop bad_frames
    mainpid > "$out/bad_frames/mainpid-after.txt"
}

row_state_full() {
    record_unit state_full
    mark state_full full
    dd if=/dev/zero of="$SD/fill" bs=4k 2> "$out/state_full/dd.txt" || true
    cp "$SD/state.json" "$out/state_full/before.json"   # no save can succeed from here
    df -k "$SD" > "$out/state_full/df.txt"
    sleep 9
    cp "$SD/state.json" "$out/state_full/during.json"
    ls -la "$SD" > "$out/state_full/ls-during.txt"
    systemctl is-active "$svc" > "$out/state_full/active-during.txt"
    rm -f "$SD/fill"
    mark state_full space
    sleep 5
    cp "$SD/state.json" "$out/state_full/after.json"
    mainpid > "$out/state_full/mainpid-after.txt"
}

row_clock_step() {
    cap_start clock_step
    more_frames clock_step 20
    record_unit clock_step
    health_now
    mark clock_step start
    sleep 3
    date -s "+1 hour" > /dev/null
    mark clock_step forward
    sleep 5
    date -s "-1 hour" > /dev/null
    mark clock_step back
    sleep 5
    mark clock_step end
    health_now
    cap_stop clock_step
    mainpid > "$out/clock_step/mainpid-after.txt"
}

row_sighup() {
    cap_start sighup
    more_frames sighup 20
    record_unit sighup
    cp /etc/apest/apest.toml /run/apest-good.toml
    { cat /run/apest-good.toml; printf '\n[output]\nestimate_rate_hz = "fast"\n'; } > /etc/apest/apest.toml
    mark sighup broken
    systemctl reload "$svc"
    sleep 3
    { cat /run/apest-good.toml; printf '\n[output]\nestimate_rate_hz = 5\n'; } > /etc/apest/apest.toml
    mark sighup good
    systemctl reload "$svc"
    wait_until 90 event_above config_reloaded 0
    mark sighup slow
    sleep 6
    mark sighup slow_end
    cp /run/apest-good.toml /etc/apest/apest.toml
    systemctl reload "$svc"
    sleep 2
    cap_stop sighup
    mainpid > "$out/sighup/mainpid-after.txt"
}

# From here on the unit runs with test-only fault injection: every save pauses with
# half of its temporary file written (so a kill lands mid-save), and the first event
# fit of each process raises. It applies from the next start, the watchdog's restart.
arm_injection() {
    mkdir -p /run/systemd/system/apest.service.d
    printf '[Service]\nEnvironment=APEST_FAULT_INJECT=@INJECT@\n' \
        > /run/systemd/system/apest.service.d/inject.conf
    systemctl daemon-reload
}

row_watchdog() {
    arm_injection
    cap_start watchdog
    more_frames watchdog 20
    record_unit watchdog
    pid=$(mainpid)
    nrestarts > "$out/watchdog/nrestarts-before.txt"
    mark watchdog stop
    kill -STOP "$pid"
    restarted() { local p; p=$(mainpid); [ "$p" != 0 ] && [ "$p" != "$pid" ] && [ "$(systemctl is-active "$svc" || true)" = active ]; }
    wait_until 500 restarted
    mark watchdog restarted
    nrestarts > "$out/watchdog/nrestarts-after.txt"
    more_frames watchdog 20
    cap_stop watchdog
    mainpid > "$out/watchdog/mainpid-after.txt"
}

row_kill_during_save() {
    record_unit kill_during_save
    pid=$(mainpid)
    # a save in progress: its temporary file is there (half written, paused)
    saving() { ls "$SD"/.state.json.*.tmp > /dev/null 2>&1; }
    wait_until 60 saving
    kill -9 "$pid"   # at once: the save has its pause left
    mark kill_during_save kill
    ls -la "$SD" > "$out/kill_during_save/ls-before.txt"
    cp "$SD/state.json" "$out/kill_during_save/after-kill.json"
    ls -la "$SD" > "$out/kill_during_save/ls-after-kill.txt"
    for f in "$SD"/.state.json.*.tmp; do
        cp "$f" "$out/kill_during_save/torn.tmp"
        basename "$f" >> "$out/kill_during_save/torn-name.txt"
    done
    restarted() { local p; p=$(mainpid); [ "$p" != 0 ] && [ "$p" != "$pid" ] && [ "$(systemctl is-active "$svc" || true)" = active ]; }
    wait_until 500 restarted
    mark kill_during_save restarted
    mainpid > "$out/kill_during_save/mainpid-after.txt"
}

row_second_apest() {
    cap_start second_apest
    more_frames second_apest 20
    record_unit second_apest
    mark second_apest start
    "$APEST_PYTHON" -m apest run --interface socketcan --channel vcan0 \
        --config /etc/apest/apest.toml --state-dir /run/apest-second \
        > "$out/second_apest/second.log" 2>&1 &
    second=$!
    wait_until 500 grep -q '"event": "output_id_in_use"' "$out/second_apest/second.log"
    sleep 5
    mark second_apest stop
    kill -TERM "$second"
    wait "$second" || true
    more_frames second_apest 10
    cap_stop second_apest
    mainpid > "$out/second_apest/mainpid-after.txt"
}

row_fit_error() {
    feed_stop
    cap_start fit_error
    more_frames fit_error 10
    record_unit fit_error
    mark fit_error play
    canplayer -I "$out/drive.log" vcan0=can0
    mark fit_error played
    sleep 2
    cap_stop fit_error
    status_text > "$out/fit_error/status-after.txt"
    mainpid > "$out/fit_error/mainpid-after.txt"
}

# --------------------------------------------------------------------------- run

mkdir -p "$out/setup"
( set -ex; setup ) > "$out/setup/script.log" 2>&1
rc=$?
echo "setup $rc 0 $(mono)" >> "$out/sections.txt"
if [ "$rc" = 0 ]; then
    for row in @ROWS@; do
        section "$row"
        # every row leaves apest running; if one did not, start it for the next
        systemctl is-active -q "$svc" || systemctl start "$svc" || true
    done
fi
feed_stop
systemctl stop "$svc" || true
systemctl show -p Result --value "$svc" > "$out/result.txt" || true
journalctl -u "$svc" -o json --no-pager > "$out/journal.json" || true
journalctl -u "$svc" -o short-monotonic --no-pager > "$out/journal.txt" || true
cp -a "$SD/." "$out/state-final/" 2>/dev/null || { mkdir -p "$out/state-final"; cp -a "$SD/." "$out/state-final/" || true; }
exit 0
