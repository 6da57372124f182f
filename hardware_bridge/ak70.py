"""AK70-10 MIT (impedance) mode codec — pure functions from numbers to the 8 CAN data bytes and back.

Layout (README.md, "AK70-10 codec and rounding convention"; standard 11-bit ids, frames
addressed to the motor's CAN id):

- command: `P[15:8] P[7:0] V[11:4] V[3:0]|Kp[11:8] Kp[7:0] Kd[11:4] Kd[3:0]|T[11:8] T[7:0]`
  (position 16 bits, velocity, Kp, Kd and torque 12 bits each, big-endian bit fields);
- reply: `[motor id] P[15:8] P[7:0] V[11:4] V[3:0]|T[11:8] T[7:0] [temperature] [error]`; some
  firmware sends only the first 6 bytes (no temperature, no error code): the motor config's
  `firmware.reply_bytes` says which;
- special frames: `FF×7 FC` enter motor mode, `FF×7 FD` exit motor mode, `FF×7 FE` set zero.

**Rounding convention.** A value x is first clamped to its range [lo, hi], then encoded as
`u = floor((x − lo)·(2^bits − 1)/(hi − lo))` — truncation, exactly what the MIT Cheetah / CubeMars
firmware reference `float_to_uint` does — and decoded as `x = lo + u·(hi − lo)/(2^bits − 1)`.
So decode(encode(x)) lies in (x − 1 LSB, x], one LSB = (hi − lo)/(2^bits − 1). A tolerance of 1e-9
LSB is added before the floor so that a decoded value re-encodes to the same integer despite
floating-point error. Because 2^bits − 1 is odd, zero is not representable on a symmetric range:
zero torque encodes as 0x7FF, which the motor reads as −0.0061 N·m on ±25 N·m.
Pure torque control is p = v = Kp = Kd = 0: `7F FF 7F F0 00 00 07 FF`.

Ranges and the temperature offset come from the motor config (`Ak70Limits`), never from code;
`limits=None` means the shipped AK70-10 file.
"""

from __future__ import annotations

import dataclasses
import math

from hardware_bridge.motor_config import Ak70Limits, Range, default_motor_config

POSITION_BITS = 16
VELOCITY_BITS = 12
KP_BITS = 12
KD_BITS = 12
TORQUE_BITS = 12

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])
SPECIAL_FRAMES = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", SET_ZERO: "zero"}

_ROUNDING_TOLERANCE_LSB = 1e-9


class FrameError(ValueError):
    """A frame that is not a well-formed MIT-mode reply or command."""


@dataclasses.dataclass(frozen=True)
class Ak70Command:
    """One decoded MIT-mode command (used by the simulated motor and by tests)."""

    position_rad: float
    velocity_rad_s: float
    kp: float
    kd: float
    torque_nm: float


@dataclasses.dataclass(frozen=True)
class Ak70Reply:
    """One decoded MIT-mode reply. `error_code` 0 is no error; anything else is a fault.

    A 6-byte reply carries neither: `temperature_c` and `error_code` are then None (not reported,
    which is not the same as 0 °C or "no error").
    """

    motor_id: int
    position_rad: float
    velocity_rad_s: float
    torque_nm: float
    temperature_c: float | None
    error_code: int | None


def _limits(limits: Ak70Limits | None) -> Ak70Limits:
    return default_motor_config().limits if limits is None else limits


def lsb(rng: Range, bits: int) -> float:
    """Size of one least significant bit of a field."""
    return rng.span / ((1 << bits) - 1)


def float_to_uint(x: float, rng: Range, bits: int) -> int:
    """Clamp `x` to `rng` and truncate onto `bits` bits (see the module docstring)."""
    if not math.isfinite(x):
        raise ValueError(f"cannot encode non-finite value {x!r}")
    top = (1 << bits) - 1
    x = min(max(x, rng.lo), rng.hi)
    u = math.floor((x - rng.lo) * top / rng.span + _ROUNDING_TOLERANCE_LSB)
    return min(max(u, 0), top)


def uint_to_float(u: int, rng: Range, bits: int) -> float:
    """Inverse of `float_to_uint` up to one LSB."""
    return rng.lo + u * rng.span / ((1 << bits) - 1)


def pack_command(
    position_rad: float,
    velocity_rad_s: float,
    kp: float,
    kd: float,
    torque_nm: float,
    limits: Ak70Limits | None = None,
) -> bytes:
    """Encode an MIT-mode command into 8 data bytes.

    **Arguments:** desired position (rad), velocity (rad/s), gains Kp (N·m/rad) and Kd
    (N·m·s/rad), feed-forward torque (N·m); `limits` from the motor config.

    **Returns:** the 8 data bytes. Out-of-range values are clamped; non-finite ones raise
    `ValueError` (a NaN must never be turned into a valid-looking command).
    """
    lim = _limits(limits)
    p = float_to_uint(position_rad, lim.position_rad, POSITION_BITS)
    v = float_to_uint(velocity_rad_s, lim.velocity_rad_s, VELOCITY_BITS)
    kp_u = float_to_uint(kp, lim.kp, KP_BITS)
    kd_u = float_to_uint(kd, lim.kd, KD_BITS)
    t = float_to_uint(torque_nm, lim.torque_nm, TORQUE_BITS)
    return bytes(
        (
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (kp_u >> 8),
            kp_u & 0xFF,
            kd_u >> 4,
            ((kd_u & 0xF) << 4) | (t >> 8),
            t & 0xFF,
        )
    )


def pack_torque(torque_nm: float, limits: Ak70Limits | None = None) -> bytes:
    """Pure torque command: p = v = Kp = Kd = 0."""
    return pack_command(0.0, 0.0, 0.0, 0.0, torque_nm, limits)


def unpack_command(data: bytes, limits: Ak70Limits | None = None) -> Ak70Command:
    """Decode an MIT-mode command (the motor's side of `pack_command`)."""
    data = bytes(data)
    if len(data) != 8:
        raise FrameError(f"command frame must have 8 data bytes, got {len(data)}")
    if data in SPECIAL_FRAMES:
        raise FrameError(f"{SPECIAL_FRAMES[data]} frame is not a command")
    lim = _limits(limits)
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp_u = ((data[3] & 0xF) << 8) | data[4]
    kd_u = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return Ak70Command(
        uint_to_float(p, lim.position_rad, POSITION_BITS),
        uint_to_float(v, lim.velocity_rad_s, VELOCITY_BITS),
        uint_to_float(kp_u, lim.kp, KP_BITS),
        uint_to_float(kd_u, lim.kd, KD_BITS),
        uint_to_float(t, lim.torque_nm, TORQUE_BITS),
    )


def pack_reply(
    motor_id: int,
    position_rad: float,
    velocity_rad_s: float,
    torque_nm: float,
    temperature_c: float,
    error_code: int = 0,
    limits: Ak70Limits | None = None,
    reply_bytes: int = 8,
) -> bytes:
    """Encode a reply as the motor sends it (used by the simulated motor and by tests).

    `reply_bytes=6` drops the temperature and error bytes, as some firmware does."""
    lim = _limits(limits)
    p = float_to_uint(position_rad, lim.position_rad, POSITION_BITS)
    v = float_to_uint(velocity_rad_s, lim.velocity_rad_s, VELOCITY_BITS)
    t = float_to_uint(torque_nm, lim.torque_nm, TORQUE_BITS)
    temp = min(max(round(temperature_c + lim.temperature_offset_c), 0), 255)
    return bytes(
        (
            motor_id & 0xFF,
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (t >> 8),
            t & 0xFF,
            temp,
            error_code & 0xFF,
        )
    )[:reply_bytes]


def unpack_reply(data: bytes, limits: Ak70Limits | None = None, reply_bytes: int = 8) -> Ak70Reply:
    """Decode an MIT-mode reply.

    **Arguments:** the data bytes of the frame; `limits` from the motor config; `reply_bytes`
    the length this firmware sends (8, or 6 without temperature and error code).

    **Returns:** an `Ak70Reply`. Any motor id is decoded (the caller decides whether the frame is
    its motor's); a frame of another length raises `FrameError`.
    """
    data = bytes(data)
    if reply_bytes not in (6, 8) or len(data) != reply_bytes:
        raise FrameError(f"reply frame must have {reply_bytes} data bytes, got {len(data)}")
    lim = _limits(limits)
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return Ak70Reply(
        motor_id=data[0],
        position_rad=uint_to_float(p, lim.position_rad, POSITION_BITS),
        velocity_rad_s=uint_to_float(v, lim.velocity_rad_s, VELOCITY_BITS),
        torque_nm=uint_to_float(t, lim.torque_nm, TORQUE_BITS),
        temperature_c=float(data[6]) - lim.temperature_offset_c if len(data) == 8 else None,
        error_code=data[7] if len(data) == 8 else None,
    )


def special_frame_kind(data: bytes) -> str | None:
    """`"enter"`, `"exit"` or `"zero"` for the special frames, else None."""
    return SPECIAL_FRAMES.get(bytes(data))
