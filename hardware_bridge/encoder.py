"""Hip angle sources behind one small interface: `read() -> AngleSample | None`.

- `MotorAngleSource` (default): the position in the motor's own MIT-mode reply, mapped to the hip
  angle with the motor config's joint direction and zero offset. Timestamp = when the reply was
  received, so a stale reply gives a repeated sample (and the watchdog sees its age).
- `As5048aAngleSource` (optional, `--encoder as5048a`): an AS5048A magnetic encoder on SPI,
  14 bits (0.022°). `spidev` is imported only when this source is chosen, so machines without it
  (and the simulator) never need it.

The velocity estimate for either source is in `velocity.py`.
"""

from __future__ import annotations

import dataclasses
import math
import time

from hardware_bridge.motor_config import MotorConfig


class EncoderError(RuntimeError):
    """The angle sensor reported an error (parity, error flag, SPI failure)."""


@dataclasses.dataclass(frozen=True)
class AngleSample:
    angle_deg: float
    t_s: float  # monotonic time of the measurement


def joint_angle_deg(position_rad: float, config: MotorConfig) -> float:
    """Hip angle (deg) from a motor position (rad): direction · degrees(position) + zero offset."""
    return config.direction * math.degrees(position_rad) + config.zero_offset_deg


class MotorAngleSource:
    """Angle from the newest reply of an `Ak70Motor`."""

    def __init__(self, motor, config: MotorConfig):
        self.motor = motor
        self.config = config

    def read(self) -> AngleSample | None:
        reply = self.motor.latest
        if reply is None:
            return None
        return AngleSample(joint_angle_deg(reply.position_rad, self.config), self.motor.latest_t_s)

    def close(self) -> None:
        pass


AS5048A_READ_ANGLE = (0xFF, 0xFF)  # read bit + address 0x3FFF + even parity = 0xFFFF


def parse_as5048a_word(word: int) -> float:
    """Angle (deg, 0–360) from a 16-bit AS5048A SPI response; raise `EncoderError` if it is bad.

    Bit 15 is even parity over the whole word, bit 14 the error flag, bits 13..0 the angle.
    """
    if (word & 0xFFFF).bit_count() % 2:
        raise EncoderError(f"AS5048A parity error (word 0x{word:04X})")
    if word & 0x4000:
        raise EncoderError(
            f"AS5048A error flag set (word 0x{word:04X}); clear it with a read of register 0x0001"
        )
    return (word & 0x3FFF) * 360.0 / 16384.0


class As5048aAngleSource:
    """AS5048A over SPI (mode 1). The sensor answers each read with the result of the previous
    command, so the angle is one read (one control cycle) old; `t_s` is the time of that read.

    The hip stays within ±180° of the zero, so the angle is wrapped to [−180, 180).
    """

    def __init__(
        self,
        bus: int = 0,
        device: int = 0,
        direction: int = 1,
        zero_offset_deg: float = 0.0,
        speed_hz: int = 1_000_000,
        clock=time.monotonic,
    ):
        import spidev  # lazily: only a Pi with the encoder needs it

        self.spi = spidev.SpiDev()
        self.spi.open(bus, device)
        self.spi.mode = 1
        self.spi.max_speed_hz = speed_hz
        self.direction = direction
        self.zero_offset_deg = zero_offset_deg
        self.clock = clock
        self._previous_read_t_s = None
        self.spi.xfer2(list(AS5048A_READ_ANGLE))  # prime the pipeline
        self._previous_read_t_s = clock()

    def read(self) -> AngleSample | None:
        try:
            high, low = self.spi.xfer2(list(AS5048A_READ_ANGLE))
        except OSError as exc:
            raise EncoderError(f"AS5048A SPI transfer failed: {exc}") from exc
        t_of_answer = self._previous_read_t_s
        self._previous_read_t_s = self.clock()
        raw_deg = parse_as5048a_word((high << 8) | low)
        angle = self.direction * raw_deg + self.zero_offset_deg
        angle = (angle + 180.0) % 360.0 - 180.0
        return AngleSample(angle, t_of_answer)

    def close(self) -> None:
        self.spi.close()
