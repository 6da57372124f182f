"""Motor configuration: ranges, ids, temperature offset and error table, from a file.

These numbers change between firmware versions, so they live in `ak70_10.json` (shipped with the
package, the AK70-10 defaults of DESIGN §7) and can be replaced with `--motor-config FILE`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

from hardware_bridge.errors import BadInputError
from hardware_bridge.jsonfile import read_json, validate_against

DEFAULT_MOTOR_CONFIG_PATH = Path(__file__).with_name("ak70_10.json")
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
class MotorConfig:
    """A validated motor configuration file."""

    name: str
    protocol: str
    limits: Ak70Limits
    bitrate: int
    extended_id: bool
    reply_arbitration_id: int | None  # None: accept replies on any id, matched by byte 0
    temperature_limit_c: float
    errors: dict  # int code -> description
    direction: int  # +1: motor positive = hip flexion; -1 if the motor is mounted the other way
    zero_offset_deg: float  # hip angle when the motor reads position 0
    source: str = "ak70_10.json"

    @property
    def max_torque_nm(self) -> float:
        """Largest torque magnitude the motor accepts in both directions."""
        return min(-self.limits.torque_nm.lo, self.limits.torque_nm.hi)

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
    except BadInputError as exc:
        raise exc.with_source(source) from None
    return MotorConfig(
        name=doc["name"],
        protocol=doc["protocol"],
        limits=Ak70Limits(**ranges, temperature_offset_c=float(doc["temperature_offset_c"])),
        bitrate=int(doc["can"]["bitrate"]),
        extended_id=bool(doc["can"]["extended_id"]),
        reply_arbitration_id=doc["can"]["reply_arbitration_id"],
        temperature_limit_c=float(doc["temperature_limit_c"]),
        errors={int(k): v for k, v in doc["errors"].items()},
        direction=int(doc["joint"]["direction"]),
        zero_offset_deg=float(doc["joint"]["zero_offset_deg"]),
        source=source,
    )


def load_motor_config(path: str | Path | None = None) -> MotorConfig:
    """Read and validate a motor configuration file (default: the shipped AK70-10 file)."""
    path = Path(path) if path is not None else DEFAULT_MOTOR_CONFIG_PATH
    return motor_config_from_dict(read_json(path), source=str(path))


@functools.cache
def default_motor_config() -> MotorConfig:
    """The shipped AK70-10 configuration, read once."""
    return load_motor_config(DEFAULT_MOTOR_CONFIG_PATH)
