"""Motor and rig configuration: codec ranges, firmware variant, hard caps, start-up checks.

These numbers change between motors and firmware versions, so they live in a file: `ak70_10.json`
(the default), `ak60_6.json`, `ak80_9.json`, `ak10_9.json` ship with the package, each
citing where its numbers come from, and `--motor-config FILE` (or a shipped name such as
`ak80_9`) picks another. The `caps` are the hard limits of the rig: a profile and the command-line
flags can only narrow them (see `limits.py`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

from hardware_bridge.errors import BadInputError
from hardware_bridge.jsonfile import read_json, validate_against

DEFAULT_MOTOR_CONFIG_PATH = Path(__file__).with_name("ak70_10.json")
SHIPPED_MOTOR_CONFIGS = ("ak70_10", "ak60_6", "ak80_9", "ak10_9")
MOTOR_CONFIG_SCHEMA_PATH = Path(__file__).with_name("motor_config.schema.json")
SUPPORTED_PROTOCOLS = ("mit-v1",)  # room for "servo-v3" (extended ids, other byte order)


@dataclasses.dataclass(frozen=True)
class Range:
    """A closed interval [lo, hi] that a protocol field is scaled over."""

    lo: float
    hi: float

    @property
    def span(self) -> float:
        return self.hi - self.lo


@dataclasses.dataclass(frozen=True)
class Ak70Limits:
    """What the MIT-mode codec needs: the field ranges and the temperature byte offset.

    No defaults in code on purpose: they come from the motor config file.
    """

    position_rad: Range
    velocity_rad_s: Range
    torque_nm: Range
    kp: Range
    kd: Range
    temperature_offset_c: float  # reported temperature = byte − offset


@dataclasses.dataclass(frozen=True)
class RigCaps:
    """Hard limits of the motor and rig. A profile or a flag may narrow them, never widen them."""

    peak_torque_nm: float
    torque_rate_nm_s: float
    reply_timeout_ms: float
    angle_window_deg: Range
    start_window_deg: Range  # where the hip must be when the bridge starts
    temperature_limit_c: float
    continuous_torque_nm: float  # rated (continuous) torque: the I²t limit's level
    continuous_window_s: float  # the I²t limit's averaging window
    max_speed_deg_s: float


@dataclasses.dataclass(frozen=True)
class StartupChecks:
    """What the first `check_s` seconds of zero torque must show before any assistance."""

    plausible_temperature_c: Range
    check_s: float
    min_reply_fraction: float  # replies per command sent, at the loop rate
    set_zero_wait_s: float  # how long the firmware goes quiet after set-zero


@dataclasses.dataclass(frozen=True)
class MotorConfig:
    """A validated motor configuration file."""

    name: str
    protocol: str
    limits: Ak70Limits
    bitrate: int
    extended_id: bool
    reply_arbitration_id: int | None  # None: accept replies on any id, matched by byte 0
    errors: dict  # int code -> description
    direction: int  # +1: motor positive = hip flexion; -1 if the motor is mounted the other way
    zero_offset_deg: float  # hip angle when the motor reads position 0
    caps: RigCaps
    startup: StartupChecks
    reply_bytes: int = 8  # 6: firmware without temperature and error code in its reply
    firmware: str = ""
    torque_constant_correction: float = 1.0
    source: str = "ak70_10.json"
    doc: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    @property
    def max_torque_nm(self) -> float:
        """Largest torque magnitude the codec can carry in both directions."""
        return min(-self.limits.torque_nm.lo, self.limits.torque_nm.hi)

    @property
    def torque_cap_nm(self) -> float:
        """Largest torque the bridge may command: the codec range or the peak-torque cap."""
        return min(self.max_torque_nm, self.caps.peak_torque_nm)

    @property
    def temperature_limit_c(self) -> float:
        return self.caps.temperature_limit_c

    @property
    def reports_temperature(self) -> bool:
        return self.reply_bytes == 8

    def describe_error(self, code: int) -> str:
        return self.errors.get(int(code), f"unknown error code {int(code)}")


@functools.cache
def _schema() -> dict:
    return json.loads(MOTOR_CONFIG_SCHEMA_PATH.read_text(encoding="utf-8"))


def motor_config_from_dict(doc, source: str = "motor config") -> MotorConfig:
    """Validate a parsed motor configuration; raise `BadInputError` naming the field."""
    try:
        validate_against(_schema(), doc)
        if doc["protocol"] not in SUPPORTED_PROTOCOLS:
            raise BadInputError(
                "protocol",
                f"protocol {doc['protocol']!r} is not supported by "
                f"this bridge (supported: {', '.join(SUPPORTED_PROTOCOLS)})",
            )
        if doc["can"]["extended_id"]:
            raise BadInputError("can.extended_id", "extended ids need a protocol other than mit-v1")
        ranges = {}
        for key, (lo, hi) in doc["ranges"].items():
            if not lo < hi:
                raise BadInputError(f"ranges.{key}", f"range [{lo}, {hi}] must have lo < hi")
            ranges[key] = Range(float(lo), float(hi))
        torque = ranges["torque_nm"]
        if not (torque.lo < 0 < torque.hi):
            raise BadInputError("ranges.torque_nm", "torque range must contain zero")
        if "0" not in doc["errors"]:
            raise BadInputError("errors", "error table must describe code 0 (no error)")
        caps, startup = _caps(doc["caps"]), _startup(doc["startup"])
    except BadInputError as exc:
        raise exc.with_source(source) from None
    return MotorConfig(
        name=doc["name"],
        protocol=doc["protocol"],
        limits=Ak70Limits(**ranges, temperature_offset_c=float(doc["temperature_offset_c"])),
        bitrate=int(doc["can"]["bitrate"]),
        extended_id=bool(doc["can"]["extended_id"]),
        reply_arbitration_id=doc["can"]["reply_arbitration_id"],
        errors={int(k): v for k, v in doc["errors"].items()},
        direction=int(doc["joint"]["direction"]),
        zero_offset_deg=float(doc["joint"]["zero_offset_deg"]),
        caps=caps,
        startup=startup,
        reply_bytes=int(doc["firmware"]["reply_bytes"]),
        firmware=doc["firmware"]["name"],
        torque_constant_correction=float(doc["torque_constant_correction"]),
        source=source,
        doc=doc,
    )


def _window(values, field: str) -> Range:
    lo, hi = (float(v) for v in values)
    if not lo < hi:
        raise BadInputError(field, f"window [{lo:g}, {hi:g}] must have lo < hi")
    return Range(lo, hi)


def _caps(doc: dict) -> RigCaps:
    # A peak cap above the codec's range is not an error: the lower of the two applies.
    if doc["continuous_torque_nm"] > doc["peak_torque_nm"]:
        raise BadInputError("caps.continuous_torque_nm", "must not exceed caps.peak_torque_nm")
    angle = _window(doc["angle_window_deg"], "caps.angle_window_deg")
    start = _window(doc["start_window_deg"], "caps.start_window_deg")
    if not (angle.lo <= start.lo and start.hi <= angle.hi):
        raise BadInputError("caps.start_window_deg", "must lie inside caps.angle_window_deg")
    return RigCaps(
        peak_torque_nm=float(doc["peak_torque_nm"]),
        torque_rate_nm_s=float(doc["torque_rate_nm_s"]),
        reply_timeout_ms=float(doc["reply_timeout_ms"]),
        angle_window_deg=angle,
        start_window_deg=start,
        temperature_limit_c=float(doc["temperature_limit_c"]),
        continuous_torque_nm=float(doc["continuous_torque_nm"]),
        continuous_window_s=float(doc["continuous_window_s"]),
        max_speed_deg_s=float(doc["max_speed_deg_s"]),
    )


def _startup(doc: dict) -> StartupChecks:
    return StartupChecks(
        plausible_temperature_c=_window(
            doc["plausible_temperature_c"], "startup.plausible_temperature_c"
        ),
        check_s=float(doc["check_s"]),
        min_reply_fraction=float(doc["min_reply_fraction"]),
        set_zero_wait_s=float(doc["set_zero_wait_s"]),
    )


def motor_config_path(name_or_path: str | Path | None) -> Path:
    """A shipped config by name (`ak80_9`, `AK80-9`) or a path; None is the AK70-10 default."""
    if name_or_path is None:
        return DEFAULT_MOTOR_CONFIG_PATH
    key = str(name_or_path).lower().replace("-", "_").removesuffix(".json")
    if key in SHIPPED_MOTOR_CONFIGS and not Path(name_or_path).exists():
        return DEFAULT_MOTOR_CONFIG_PATH.with_name(f"{key}.json")
    return Path(name_or_path)


def load_motor_config(path: str | Path | None = None) -> MotorConfig:
    """Read and validate a motor configuration file (default: the shipped AK70-10 file)."""
    path = motor_config_path(path)
    return motor_config_from_dict(read_json(path), source=str(path))


@functools.cache
def default_motor_config() -> MotorConfig:
    """The shipped AK70-10 configuration, read once."""
    return load_motor_config(DEFAULT_MOTOR_CONFIG_PATH)
