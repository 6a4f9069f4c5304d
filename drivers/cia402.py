"""CiA 402 protocol table shared by the master (drivers/motors.py) and the emulated drives.

Statusword/controlword bits, state decoding, EMCY error code names, the reader of PDO layouts
from an object dictionary (the layout itself is the EDS's default mapping, config/drives.eds),
and the ONE place where SI units are converted to device units and back.

Device units (docs/protocol.md, CAN): position = motor encoder increments, velocity =
increments/s, acceleration = increments/s^2 (all motor side, factor group = 1), torque = per
mille of the motor rated torque 0x6076 (mN m, motor side). SI values are output side: wheel
angle/rate for drive motors, steering angle/rate for steering motors.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import canopen
import numpy as np
from canopen.emcy import EmcyError

from rover_hil.sections import DrivesConfig

# --------------------------------------------------------------------------- objects
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
DEVICE_NAME = 0x1008
COB_ID_EMCY = 0x1014
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
IDENTITY = 0x1018
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
ABORT_CONNECTION = 0x6007
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
TARGET_POSITION = 0x607A
SOFTWARE_LIMITS = 0x607D
MAX_PROFILE_VELOCITY = 0x607F
PROFILE_ACCEL = 0x6083
PROFILE_DECEL = 0x6084
QUICK_STOP_DECEL = 0x6085
ENCODER_RESOLUTION = 0x608F
GEAR_RATIO = 0x6091
TARGET_VELOCITY = 0x60FF

DEVICE_PROFILE_402 = 402  # low 16 bits of 0x1000

PDO_NOT_VALID = 1 << 31
PDO_NO_RTR = 1 << 30  # TPDO COB-ID bit 30: no remote request (RTR is not supported)
COB_ID_29_BIT = 1 << 29
SYNC_COB_ID = 0x80
NMT_COB_ID = 0x000
HEARTBEAT_BASE = 0x700
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280)  # TPDO1, TPDO2 (predefined connection set): the ones we map
RPDO_BASE = (0x200, 0x300)
# Every TPDO of the predefined connection set (TPDO1-4) and the SDO server's responses.
PREDEFINED_TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
SDO_RESPONSE_BASE = 0x580

# Modes of operation (0x6060) used here: profile velocity, cyclic synchronous position and
# velocity (config/drives.yaml drive_mode, steer_mode).
MODE_PV, MODE_CSP, MODE_CSV = 3, 8, 9
VELOCITY_MODES = frozenset({MODE_PV, MODE_CSV})


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """PDO mapping entry (CiA 301): index << 16 | subindex << 8 | length in bits."""
    return (index << 16) | (subindex << 8) | bits


SYNC_TRANSMISSION = 1  # transmission type: every SYNC
_STRUCT_CODES = {8: "B", 16: "H", 32: "I", 64: "Q"}
_SIGNED_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}


@dataclass(frozen=True)
class PdoLayout:
    """One PDO as an object dictionary configures it (communication + mapping record)."""

    number: int  # 1-based: TPDO1, RPDO2, ...
    comm: int  # 0x1400 + n (RPDO) or 0x1800 + n (TPDO)
    mapping: int  # 0x1600 + n or 0x1A00 + n
    cob_id: int  # 11-bit COB-ID
    valid: bool
    trans_type: int
    entries: tuple[tuple[int, int, int], ...]  # (index, subindex, bits), in frame order
    codec: struct.Struct  # little-endian payload of the mapped values

    @property
    def indices(self) -> tuple[int, ...]:
        return tuple(e[0] for e in self.entries)


def pdo_layouts(
    od: canopen.ObjectDictionary, value: Callable[[int, int], int], transmit: bool
) -> list[PdoLayout]:
    """Every TPDO (`transmit`) or RPDO of `od`, with values from `value(index, subindex)`:
    the EDS defaults for the master (`eds_value`), the live object dictionary for a drive.
    This is the one reader of a PDO layout; the layout's one source is config/drives.eds."""
    comm0, map0 = (TPDO_COMM, TPDO_MAP) if transmit else (RPDO_COMM, RPDO_MAP)
    out = []
    for n in range(512):
        if comm0 + n not in od:
            break
        cob = value(comm0 + n, 1)
        entries = []
        fmt = "<"
        for k in range(1, value(map0 + n, 0) + 1):
            e = value(map0 + n, k)
            idx, sub, bits = e >> 16, (e >> 8) & 0xFF, e & 0xFF
            obj = (
                od[idx]
                if sub == 0 and isinstance(od[idx], canopen.objectdictionary.ODVariable)
                else od[idx][sub]
            )
            signed = obj.data_type in canopen.objectdictionary.SIGNED_TYPES
            fmt += (_SIGNED_CODES if signed else _STRUCT_CODES)[bits]
            entries.append((idx, sub, bits))
        out.append(
            PdoLayout(
                number=n + 1,
                comm=comm0 + n,
                mapping=map0 + n,
                cob_id=cob & 0x7FF,
                valid=not cob & PDO_NOT_VALID,
                trans_type=value(comm0 + n, 2),
                entries=tuple(entries),
                codec=struct.Struct(fmt),
            )
        )
    return out


def eds_value(od: canopen.ObjectDictionary) -> Callable[[int, int], int]:
    """value(index, subindex) of the EDS file's defaults (ParameterValue if a DCF sets one)."""

    def value(index: int, subindex: int) -> int:
        obj = od[index][subindex]
        return obj.value if obj.value is not None else obj.default

    return value


# --------------------------------------------------------------------------- controlword
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # active low
CW_ENABLE_OPERATION = 1 << 3
CW_FAULT_RESET = 1 << 7

# Command values (bit 7 = 0); fault reset is the 0 -> 1 edge of bit 7.
CMD_SHUTDOWN = 0x06
CMD_SWITCH_ON = 0x07
CMD_DISABLE_OPERATION = 0x07
CMD_ENABLE_OPERATION = 0x0F
CMD_DISABLE_VOLTAGE = 0x00
CMD_QUICK_STOP = 0x02
CMD_FAULT_RESET = 0x80

# --------------------------------------------------------------------------- statusword
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # active low: 0 = quick stop active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"

    # Enum's own __hash__ is a Python function (hash of the name); the members are singletons
    # compared by identity, so the identity hash is the same relation at C speed. The drives
    # and the master look states up in sets and dicts some 40 times per SYNC.
    __hash__ = object.__hash__


# (mask, value, state): CiA 402 statusword patterns, bits 0-3, 5, 6.
STATE_PATTERNS: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

# The statusword bits (of the pattern above) each state shows; voltage enabled from RTSO on.
STATE_BITS: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21 | SW_VOLTAGE_ENABLED,
    State.SWITCHED_ON: 0x23 | SW_VOLTAGE_ENABLED,
    State.OPERATION_ENABLED: 0x27 | SW_VOLTAGE_ENABLED,
    State.QUICK_STOP_ACTIVE: 0x07 | SW_VOLTAGE_ENABLED,
    State.FAULT_REACTION_ACTIVE: 0x0F | SW_VOLTAGE_ENABLED,
    State.FAULT: 0x08,
}


def decode_state(statusword: int) -> State | None:
    """The CiA 402 state shown by a statusword, or None for a pattern no state has."""
    for mask, value, state in STATE_PATTERNS:
        if statusword & mask == value:
            return state
    return None


# --------------------------------------------------------------------------- EMCY
# CiA 301 / CiA 402 error codes (0x603F and EMCY) this project names exactly; every other
# code is named by its class from canopen's EmcyError descriptions.
EMCY_NAMES: dict[int, str] = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit / earth leakage",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x5441: "input enable (STO) missing",
    0x6320: "parameter error",
    0x7121: "motor blocked",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard error or heartbeat error",
    0x8140: "recovered from bus off",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8400: "velocity speed controller deviation",
    0x8611: "following error",
    0x8612: "reference limit",
    0xFF00: "device specific",
}


def emcy_name(code: int) -> str:
    """Human name of a CiA 301/402 error code, e.g. 0x8130 -> 'life guard error or heartbeat
    error', 0x2399 -> 'current (0x2399)' (the class, from canopen's EmcyError)."""
    if code in EMCY_NAMES:
        return EMCY_NAMES[code]
    desc = EmcyError(code, 0, b"", 0.0).get_desc()
    return f"{desc.lower()} (0x{code:04X})" if desc else f"unknown error 0x{code:04X}"


def error_register_for(code: int) -> int:
    """Error register 0x1001 bits for an error code: bit 0 generic plus the class bit
    (communication = 0x81xx and 0x82xx protocol errors: PDO length, SYNC length)."""
    if code == 0:
        return 0
    reg = 0x01
    top = code & 0xF000
    if top == 0x2000:
        reg |= 0x02
    elif top == 0x3000:
        reg |= 0x04
    elif top == 0x4000:
        reg |= 0x08
    elif code & 0xFF00 in (0x8100, 0x8200):
        reg |= 0x10
    elif top == 0x6000 or top == 0x8000:
        reg |= 0x20
    elif code & 0xFF00 == 0xFF00:
        reg |= 0x80
    return reg


# --------------------------------------------------------------------------- units
@dataclass(frozen=True)
class Units:
    """SI (output side) <-> device units (motor side) of one kind of motor."""

    counts_per_rev: int  # motor encoder increments per motor revolution (0x608F)
    gear_ratio: float  # motor revolutions per output revolution (0x6091)
    rated_torque_mnm: float  # motor rated torque 0x6076 [mN m]

    @functools.cached_property
    def counts_per_rad(self) -> float:
        # Cached (in the instance's __dict__, which a frozen dataclass's fields, equality and
        # hash leave out): the master converts with it four times a cycle.
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)

    def rad_to_counts(self, rad: Any) -> Any:
        """Angle [rad] -> increments (rounded: the encoder's quantisation)."""
        return np.rint(np.asarray(rad, dtype=float) * self.counts_per_rad).astype(np.int64)

    def counts_to_rad(self, counts: Any) -> Any:
        return np.asarray(counts, dtype=float) / self.counts_per_rad

    # velocity [rad/s] <-> increments/s, acceleration [rad/s^2] <-> increments/s^2: same factor
    rad_s_to_counts_s = rad_to_counts
    counts_s_to_rad_s = counts_to_rad
    rad_s2_to_counts_s2 = rad_to_counts
    counts_s2_to_rad_s2 = counts_to_rad

    def nm_to_torque(self, nm: Any) -> Any:
        """Output-side torque [N m] -> per mille of the motor rated torque (int16, clipped)."""
        motor_mnm = np.asarray(nm, dtype=float) * 1000.0 / self.gear_ratio
        pm = np.rint(motor_mnm / self.rated_torque_mnm * 1000.0)
        return np.clip(pm, -32768, 32767).astype(np.int64)

    def torque_to_nm(self, per_mille: Any) -> Any:
        motor_mnm = np.asarray(per_mille, dtype=float) * self.rated_torque_mnm / 1000.0
        return motor_mnm * self.gear_ratio / 1000.0

    # The same conversions of a few values in Python floats, into one new float array: the
    # same IEEE operations in the same order as the numpy ones above, at a fraction of their
    # per-call cost (the master's feedback converts 4 values 4 times every cycle).
    def counts_to_rad_array(self, counts: list[int]) -> np.ndarray:
        cpr = self.counts_per_rad
        return np.array([float(c) / cpr for c in counts])

    def torque_to_nm_array(self, per_mille: list[int]) -> np.ndarray:
        rated, gear = self.rated_torque_mnm, self.gear_ratio
        return np.array([float(v) * rated / 1000.0 * gear / 1000.0 for v in per_mille])


def units_for(drives: DrivesConfig, kind: str, rated_torque_mnm: float) -> Units:
    """Units of the drive ('drive') or steering ('steer') motors of drives.yaml."""
    if kind not in ("drive", "steer"):
        raise ValueError(f"motor kind must be 'drive' or 'steer' (got {kind!r})")
    gear = drives.drive_gear_ratio if kind == "drive" else drives.steer_gear_ratio
    return Units(drives.encoder_counts_per_rev, gear, rated_torque_mnm)


def gear_fraction(gear_ratio: float) -> tuple[int, int]:
    """0x6091 (motor revolutions, shaft revolutions) for a gear ratio (integers)."""
    from fractions import Fraction

    f = Fraction(gear_ratio).limit_denominator(1000)
    return f.numerator, f.denominator
