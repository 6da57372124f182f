"""The limits a run enforces: the config's caps, narrowed by the profile and the flags. Pure.

The motor/rig config holds the hard limits (`caps`). A profile (its `limits`) and the command-line
flags can only narrow them: the tighter value wins, and a flag beyond a cap is refused as bad
input, because someone who typed a looser number expected it to apply and it must not. A
profile's wider window is narrowed silently: the profile describes the assistance, the config
the rig it runs on.
"""

from __future__ import annotations

import dataclasses

from hardware_bridge.errors import BadInputError
from hardware_bridge.i2t import ContinuousTorqueLimit
from hardware_bridge.motor_config import MotorConfig, Range
from hardware_bridge.profile import Profile
from hardware_bridge.safety import SafetyLimits


@dataclasses.dataclass(frozen=True)
class RunLimits:
    safety: SafetyLimits
    start_window_deg: Range


def _beyond(flag: str, value: float, cap: float, unit: str, config: MotorConfig, field: str):
    return BadInputError(
        flag,
        f"{value:g} {unit} is beyond the cap {cap:g} {unit} ({config.source}: caps.{field}); "
        "a flag can only narrow a cap",
    )


def narrow_upper(flag, value, cap, unit, config, field) -> float:
    """`value` if given and not above `cap`, `cap` if not given; bad input above the cap."""
    if value is None:
        return cap
    if value > cap:
        raise _beyond(flag, value, cap, unit, config, field)
    return float(value)


def narrow_window(flags, values, cap: Range, config, field) -> Range:
    """Narrow a window by optional (lo, hi) flag values; a flag outside the cap is bad input."""
    (lo_flag, hi_flag), (lo, hi) = flags, values
    if lo is not None and lo < cap.lo:
        raise _beyond(lo_flag, lo, cap.lo, "deg", config, field)
    if hi is not None and hi > cap.hi:
        raise _beyond(hi_flag, hi, cap.hi, "deg", config, field)
    return Range(cap.lo if lo is None else float(lo), cap.hi if hi is None else float(hi))


def resolve_limits(
    config: MotorConfig, profile: Profile | None, options, rate_hz: float
) -> RunLimits:
    """Every limit of a run from the config's caps, the profile and the parsed options.

    `options` has the `run` flags (`max_torque`, `max_torque_rate`, `reply_timeout_ms`,
    `angle_min_deg`, `angle_max_deg`, `start_min_deg`, `start_max_deg`, `temperature_limit_c`,
    `continuous_torque_nm`, `max_speed_deg_s`), each None when not given.
    **Raises:** `BadInputError` naming the flag, for a flag beyond a cap or an empty window.
    """
    caps = config.caps
    get = lambda name: getattr(options, name, None)
    max_torque = narrow_upper(
        "--max-torque", get("max_torque"), config.torque_cap_nm, "N*m", config, "peak_torque_nm"
    )
    if profile is not None:
        max_torque = min(max_torque, profile.max_torque_nm)
    rate = narrow_upper(
        "--max-torque-rate",
        get("max_torque_rate"),
        caps.torque_rate_nm_s,
        "N*m/s",
        config,
        "torque_rate_nm_s",
    )
    timeout_ms = narrow_upper(
        "--reply-timeout-ms",
        get("reply_timeout_ms"),
        caps.reply_timeout_ms,
        "ms",
        config,
        "reply_timeout_ms",
    )
    temperature = narrow_upper(
        "--temperature-limit-c",
        get("temperature_limit_c"),
        caps.temperature_limit_c,
        "C",
        config,
        "temperature_limit_c",
    )
    continuous = narrow_upper(
        "--continuous-torque-nm",
        get("continuous_torque_nm"),
        caps.continuous_torque_nm,
        "N*m",
        config,
        "continuous_torque_nm",
    )
    speed = narrow_upper(
        "--max-speed-deg-s",
        get("max_speed_deg_s"),
        caps.max_speed_deg_s,
        "deg/s",
        config,
        "max_speed_deg_s",
    )
    window = narrow_window(
        ("--angle-min-deg", "--angle-max-deg"),
        (get("angle_min_deg"), get("angle_max_deg")),
        caps.angle_window_deg,
        config,
        "angle_window_deg",
    )
    if profile is not None:
        window = Range(max(window.lo, profile.angle_min_deg), min(window.hi, profile.angle_max_deg))
    if not window.lo < window.hi:
        raise BadInputError("--angle-min-deg/--angle-max-deg", "the angle window is empty")
    start = narrow_window(
        ("--start-min-deg", "--start-max-deg"),
        (get("start_min_deg"), get("start_max_deg")),
        caps.start_window_deg,
        config,
        "start_window_deg",
    )
    start = Range(max(start.lo, window.lo), min(start.hi, window.hi))
    if not start.lo < start.hi:
        raise BadInputError(
            "--start-min-deg/--start-max-deg", "the start window is empty inside the angle window"
        )
    safety = SafetyLimits(
        max_torque_nm=max_torque,
        angle_min_deg=window.lo,
        angle_max_deg=window.hi,
        rate_hz=rate_hz,
        max_torque_rate_nm_s=rate,
        reply_timeout_s=timeout_ms / 1e3,
        temperature_limit_c=temperature,
        max_speed_deg_s=speed,
        continuous=ContinuousTorqueLimit.from_seconds(
            continuous, caps.continuous_window_s, rate_hz
        ),
    )
    return RunLimits(safety, start)
