"""A drive in apest's layout re-encoded onto a foreign bus (tests/data/dbc/coach_*.dbc).

The coach's buses: 11-bit ids, Motorola wheel speeds at 50 Hz (every other frame
of the drive), chamber pressures in kPa two wheels per frame behind a multiplexer
(both pages at the drive's pressure times), driver and retarder flags with value
tables instead of J1939 codes (a J1939 "no value" becomes the table's "not
available" or "SNA" value), the powertrain on a second DBC, and unrelated traffic:
steering, float IMU frames, a multiplexed diagnostic message, a 29-bit gateway
frame, ids no DBC knows, and 29-bit frames whose id has the number of the pressure
message's 11-bit id. Every signal the drive carries keeps its raw value (the scales
are the same), so the two logs say the same thing but for the dropped speed frames.

>>> cfg_text = config_text(Path("x"))
>>> 'dbc = [' in cfg_text and '"BRK_PRES.PRES_FL"' in cfg_text
True
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import cantools

from apest.io.codec import compile_signal
from apest.io.frames import Frame, format_line
from apest.io.logformats import iter_log

ROOT = Path(__file__).resolve().parents[1]
DBC_DIR = ROOT / "tests" / "data" / "dbc"
CHASSIS, POWERTRAIN = DBC_DIR / "coach_chassis.dbc", DBC_DIR / "coach_powertrain.dbc"

APEST = cantools.database.load_file(str(ROOT / "dbc" / "apest.dbc"))
_CH = cantools.database.load_file(str(CHASSIS), strict=False)
_PT = cantools.database.load_file(str(POWERTRAIN), strict=False)

WHEELS = (("FL", 1, "left"), ("FR", 1, "right"), ("RL", 2, "left"), ("RR", 2, "right"))


def config_text(dbc_dir: Path = DBC_DIR, *, pressure: str | None = None) -> str:
    """The coach's config: both DBCs, every input mapped. ``pressure``: one signal for
    every wheel (hydraulic brakes) instead of the per-wheel chamber pressures."""
    lines = [
        "[can]",
        f'dbc = ["{dbc_dir / CHASSIS.name}", "{dbc_dir / POWERTRAIN.name}"]',
        "",
        "[inputs]",
        'brake_pedal = "ESC_STAT.BRK_PEDAL"',
        'accelerator_pedal = "EMS1.ACC_PEDAL"',
        'brake_switch = "ESC_STAT.BRK_SW"',
        'abs_active = "ESC_STAT.ABS_ACT"',
        'retarder_active = "RET_STAT.RET_ACT"',
        'exhaust_brake_active = "RET_STAT.EXH_BRK_ACT"',
        'clutch_open = "EMS1.CLUTCH_SW"',
        'road_slope = "DRV_TRQ.ROAD_GRADE"',
        'wheel_torque = "DRV_TRQ.WHL_TRQ"',
        'torque_loss = "DRV_TRQ.TRQ_LOSS"',
    ]
    for w, axle, side in WHEELS:
        lines += [
            "",
            f"[wheels.{w}]",
            f'speed = "WHL_SPD.WHL_SPD_{w}"',
            f'pressure = "{pressure or f"BRK_PRES.PRES_{w}"}"',
            f"axle = {axle}",
            f'side = "{side}"',
            f"driven = {'true' if axle == 2 else 'false'}",
        ]
    return "\n".join(lines) + "\n"


_COMPILED = {
    m.frame_id: [(s.name, compile_signal(s, m)) for s in m.signals] for m in APEST.messages
}


def _raws(frame: Frame) -> tuple[str, dict[str, int | None]]:
    """The apest frame's message and its raw values, signed where the signal is (None:
    a J1939 no-value code)."""
    msg = APEST.get_message_by_frame_id(frame.can_id)
    raw = msg.decode(frame.data, decode_choices=False, scaling=False)
    bits = int.from_bytes(frame.data, "little")
    out: dict[str, int | None] = {}
    for name, cs in _COMPILED[frame.can_id]:
        out[name] = None if cs.decode(bits) != cs.decode(bits) else int(raw[name])
    return msg.name, out


def _or(raw: int | None, code: int) -> int:
    return code if raw is None else raw


def _encode(db: Any, name: str, raws: dict[str, int]) -> bytes:
    msg = db.get_message_by_name(name)
    data: bytes = msg.encode(raws, scaling=False, strict=False, padding=True)
    return data


def reencode(src: Path, dst: Path, *, speed_every: int = 2, seed: int = 1) -> int:
    """Write ``src`` (apest's layout) to ``dst`` on the coach's buses; returns the lines."""
    rng = random.Random(seed)
    out: list[str] = []

    def put(t: float, can_id: int, data: bytes, extended: bool = False) -> None:
        out.append(format_line(t, "can0", can_id, data, extended=extended))

    n_speed = n_tick = 0
    alive = 0
    for item in iter_log(src):
        if not isinstance(item, Frame):
            continue
        name, r = _raws(item)
        t = item.t
        if name == "EBS_WheelSpeeds":
            n_speed += 1
            if (n_speed - 1) % speed_every:
                continue
            raws = {f"WHL_SPD_{w}": _or(r[f"WheelSpeed{w}"], 0xFFFF) for w, _, _ in WHEELS}
            put(t, 0x1A0, _encode(_CH, "WHL_SPD", raws))
        elif name == "EBS_BrakePressures":
            alive = (alive + 1) % 16
            for page, (a, b) in enumerate((("FL", "FR"), ("RL", "RR"))):
                raws = {
                    "PRES_MUX": page,
                    "PRES_QUAL": 0,
                    "PRES_ALIVE": alive,
                    f"PRES_{a}": _or(r[f"BrakePressure{a}"], 0xFFFF),
                    f"PRES_{b}": _or(r[f"BrakePressure{b}"], 0xFFFF),
                    "SUPPLY_PRES" if page == 0 else "PARK_PRES": 160,
                }
                put(t, 0x2A0, _encode(_CH, "BRK_PRES", raws))
        elif name == "EBS_Driver":
            n_tick += 1
            esc = {
                "ABS_ACT": _or(r["AbsActive"], 3),
                "BRK_SW": _or(r["BrakeSwitch"], 3),
                "ESC_ACT": 0,
                "BRK_PEDAL": _or(r["BrakePedalPosition"], 255),
                "VEH_SPD": 5000,
                "YAW_RATE": rng.randint(-40, 40),
                "ESC_CRC": rng.randint(0, 255),
            }
            put(t, 0x1F0, _encode(_CH, "ESC_STAT", esc))
            ret = {
                "RET_ACT": _or(r["RetarderActive"], 3),
                "EXH_BRK_ACT": _or(r["ExhaustBrakeActive"], 3),
                "RET_TQ_PCT": 0,
                "RET_OIL_T": 11000,
            }
            put(t + 1e-4, 0x3C0, _encode(_CH, "RET_STAT", ret))
            ems = {
                "CLUTCH_SW": _or(r["ClutchOpen"], 3),
                "KICKDOWN": 0,
                "ACC_PEDAL": _or(r["AcceleratorPedalPosition"], 254),
                "ENG_SPD": 4800 + rng.randint(0, 40),
                "ENG_TQ_ACT": 125,
                "EMS1_ALIVE": n_tick % 16,
            }
            put(t + 2e-4, 0xC8, _encode(_PT, "EMS1", ems))
            # unrelated traffic
            steer = {"STEER_ANG": rng.randint(-30, 30), "STEER_SPD": 0}
            steer["STEER_ALIVE"] = n_tick % 16
            put(t + 3e-4, 0x3E8, _encode(_CH, "STEER_ANGLE", steer))
            imu = _CH.get_message_by_name("IMU").encode(
                {"LAT_ACC": rng.uniform(-0.3, 0.3), "LONG_ACC": rng.uniform(-1.0, 1.0)}
            )
            put(t + 4e-4, 0x101, imu)
            put(t + 5e-4, 0x2A0, rng.randbytes(8), extended=True)  # 0x2A0 in the 29-bit space
            if n_tick % 10 == 0:
                # EMS2's overlapping signals do not encode through cantools: its bytes as sent
                put(t + 6e-4, 0xC9, bytes([0x47, 0x83, 0xA5, 0x19, 0x90, 0x01, 0xFF, 0xFF]))
                ccvs = {"PARK_BRK": 0, "VEH_SPD_GW": 12800}
                put(t + 7e-4, 0x18FEF100, _encode(_PT, "CCVS_GW", ccvs), extended=True)
                put(t + 8e-4, 0x7DF, bytes([0x02, 0x01, 0x0D, 0, 0, 0, 0, 0]))
                put(t + 9e-4, 0x18DAF1EE, rng.randbytes(8), extended=True)
            if n_tick % 100 == 0:
                page = 1 + (n_tick // 100) % 3
                diag = {"DIAG_MUX": page, "OIL_T": 120, "OIL_LVL": 150, "CLUTCH_WEAR": 4000}
                diag = {k: v for k, v in diag.items() if k == "DIAG_MUX" or k == (
                    "OIL_T", "OIL_LVL", "CLUTCH_WEAR")[page - 1]}  # fmt: skip
                put(t + 9.5e-4, 0x601, _encode(_PT, "TCU_DIAG", diag))
        elif name == "EBS_Vehicle":
            trq = {
                "ROAD_GRADE": _or(r["RoadSlope"], 0x7FFF),
                "WHL_TRQ": _or(r["WheelTorque"], 0x7FFF),
                "TRQ_LOSS": _or(r["TorqueLoss"], 0xFFFF),
                "GEAR": 5,
                "SHIFT_ACT": 0,
            }
            put(t, 0x2B0, _encode(_PT, "DRV_TRQ", trq))
    dst.write_text("\n".join(out) + "\n", encoding="ascii")
    return len(out)


# -- a car with hydraulic brakes (dbc/examples/hatchback.dbc, docs/vehicles.md) ----------

HATCHBACK = ROOT / "dbc" / "examples" / "hatchback.dbc"
_CAR = cantools.database.load_file(str(HATCHBACK), strict=False)
PSI_BAR = 0.06894757293168361


def car_config_text(dbc: str | Path = HATCHBACK) -> str:
    """The hatchback's config: one master-cylinder pressure for every wheel, speeds in m/s
    at 50 Hz (interpolated onto the tick), the inputs a car does not send set to ""."""
    lines = [
        "[can]",
        f'dbc = "{dbc}"',
        'resample = "linear"  # wheel speeds at 50 Hz',
        "",
        "[inputs]",
        'brake_pedal = ""',
        'accelerator_pedal = "ENG1.ACC_PEDAL"',
        'brake_switch = "ESP2.BRK_LIGHT"',
        'abs_active = "ESP2.ABS_ACT"',
        'retarder_active = ""',
        'exhaust_brake_active = ""',
        'clutch_open = ""',
        'road_slope = ""',
        'wheel_torque = ""',
        'torque_loss = ""',
    ]
    for w, axle, side in WHEELS:
        lines += [
            "",
            f"[wheels.{w}]",
            f'speed = "WHL_SPD.WHL_SPD_{w}"',
            'pressure = "ESP2.CYL_PRES"  # the master cylinder: hydraulic brakes',
            f"axle = {axle}",
            f'side = "{side}"',
            f"driven = {'true' if axle == 1 else 'false'}  # front-wheel drive",
        ]
    return "\n".join(lines) + "\n"


def reencode_car(src: Path, dst: Path, *, master: str = "FL", seed: int = 1) -> int:
    """Write ``src`` (apest's layout) to ``dst`` on the hatchback's bus: the ``master``
    wheel's pressure as the master-cylinder pressure (psi), speeds in m/s at 50 Hz."""
    rng = random.Random(seed)
    out: list[str] = []

    def put(t: float, can_id: int, data: bytes) -> None:
        out.append(format_line(t, "can0", can_id, data, extended=False))

    n_speed = n_pres = n_drv = 0
    flags: dict[str, int | None] = {"AbsActive": 0, "BrakeSwitch": 0}
    for item in iter_log(src):
        if not isinstance(item, Frame):
            continue
        name, r = _raws(item)
        t = item.t
        if name == "EBS_WheelSpeeds":
            n_speed += 1
            if (n_speed - 1) % 2:
                continue
            raws = {}
            for w, _, _ in WHEELS:
                raw = r[f"WheelSpeed{w}"]
                raws[f"WHL_SPD_{w}"] = 65535 if raw is None else round(raw / 256 / 3.6 / 0.001)
            put(t, 0x386, _encode(_CAR, "WHL_SPD", raws))
        elif name == "EBS_BrakePressures":
            n_pres += 1
            page = (n_pres - 1) % 2
            if page == 0:
                p = r[f"BrakePressure{master}"]
                esp = {
                    "ESP2_MUX": 0,
                    "ABS_ACT": _or(flags["AbsActive"], 3),
                    "ESP_ACT": 0,
                    "BRK_LIGHT": _or(flags["BrakeSwitch"], 3),
                    "CYL_PRES": 65535 if p is None else round(p * 0.001 / PSI_BAR / 0.01),
                }
            else:
                esp = {"ESP2_MUX": 1, "LAT_ACCEL": rng.randint(-20, 20), "LONG_ACCEL": 0}
            esp["ESP2_ALIVE"] = n_pres % 16
            put(t, 0x220, _encode(_CAR, "ESP2", esp))
        elif name == "EBS_Driver":
            n_drv += 1
            flags = {"AbsActive": r["AbsActive"], "BrakeSwitch": r["BrakeSwitch"]}
            acc = r["AcceleratorPedalPosition"]
            pedal = 255 if acc is None else min(254, round(acc * 0.4 / 0.390625))
            rpm = 8000 + rng.randint(0, 80)
            # ENG1's overlapping TQ_REF / CAN_VER do not encode through cantools: by hand
            eng = bytes([0, pedal, rpm & 0xFF, rpm >> 8, 0x16, 0xFF, 0xFF, 0xFF])
            put(t + 1e-4, 0x329, eng)
            steer = {"STEER_ANGLE": rng.randint(-20, 20), "STEER_RATE": 0, "STEER_STAT": 0}
            steer |= {"STEER_ALIVE": n_drv % 16, "STEER_CRC": rng.randint(0, 15)}
            put(t + 2e-4, 0x2B0, _encode(_CAR, "STEER", steer))
            if n_drv % 10 == 0:
                put(t + 3e-4, 0x52A, _encode(_CAR, "CLUSTER", {"DISP_SPEED": 50,
                                                               "ODOMETER": 412345}))  # fmt: skip
    dst.write_text("\n".join(out) + "\n", encoding="ascii")
    return len(out)
