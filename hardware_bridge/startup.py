"""Start-up checks, run on the first cycles of zero torque, before any assistance. Pure.

Each catches an everyday way to hurt someone on the first non-zero command:

- `start-window`: the measured hip angle must lie inside the config's start window. After a power
  cycle the rotor-side encoder of a 10:1 gearbox can come up a whole multiple of 36° off (one
  rotor turn is 36° at the output), and then every angle the profile sees is wrong by that much;
- `start-temperature`: the reported temperature must be plausible for a motor that was just
  switched on (0–70 °C by default). Anything else means the firmware encodes temperature
  differently from the config (another offset, or no temperature byte at all), and then the
  over-temperature trip would be blind;
- `start-reply-rate`: replies must arrive at the loop rate (at least `min_reply_fraction` of the
  commands sent get one), or the watchdog and the angle would run on stale data.

A failure is a trip (exit status 3), with one line saying what was seen and what was expected.
"""

from __future__ import annotations

import dataclasses

from hardware_bridge.motor_config import MotorConfig, Range
from hardware_bridge.safety import Fault


@dataclasses.dataclass(frozen=True)
class StartupExpectations:
    start_window_deg: Range
    plausible_temperature_c: Range
    check_s: float = 0.1
    min_reply_fraction: float = 0.9

    @classmethod
    def from_config(cls, config: MotorConfig, start_window_deg: Range | None = None):
        return cls(
            start_window_deg or config.caps.start_window_deg,
            config.startup.plausible_temperature_c,
            config.startup.check_s,
            config.startup.min_reply_fraction,
        )


def check_start_sample(
    angle_deg: float | None, temperature_c: float | None, expect: StartupExpectations
) -> Fault | None:
    """Angle and temperature of one reply during the start-up cycles."""
    window = expect.start_window_deg
    if angle_deg is not None and not window.lo <= angle_deg <= window.hi:
        return Fault(
            "start-window",
            f"measured angle {angle_deg:.1f} deg, expected inside the start window "
            f"[{window.lo:g}, {window.hi:g}] deg (after a power cycle the encoder can read a "
            "multiple of 36 deg off: check the pose, then run `hardware_bridge zero`)",
        )
    plausible = expect.plausible_temperature_c
    if temperature_c is not None and not plausible.lo <= temperature_c <= plausible.hi:
        return Fault(
            "start-temperature",
            f"motor reports {temperature_c:.0f} C at enable, expected {plausible.lo:g}..."
            f"{plausible.hi:g} C: its temperature encoding differs from the motor config "
            "(temperature_offset_c, firmware.reply_bytes)",
        )
    return None


def check_reply_rate(commands: int, replies: int, expect: StartupExpectations) -> Fault | None:
    """Replies received for the commands sent during the start-up cycles."""
    fraction = replies / commands if commands else 0.0
    if fraction >= expect.min_reply_fraction:
        return None
    return Fault(
        "start-reply-rate",
        f"{replies} replies to {commands} commands ({100 * fraction:.0f} %) in the first "
        f"{expect.check_s * 1e3:.0f} ms, expected at least {100 * expect.min_reply_fraction:.0f} "
        "% (one per command, at the loop rate)",
    )
