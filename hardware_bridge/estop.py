"""Emergency-stop inputs. Any of them trips the supervisor (`estop`, exit status 3).

- **GPIO** (`--estop-gpio BCM_PIN`, on a Pi): wire a normally-closed e-stop contact between the
  pin and GND; the pin's internal pull-up holds it LOW while the contact is closed. Pressing the
  button — or a cut wire, or a loose connector — lets the pin go HIGH and trips. `RPi.GPIO` is
  imported only when this option is given (on a Pi 5 install `rpi-lgpio`, which provides it).
- **Signal** (everywhere on POSIX): `SIGUSR1` (`kill -USR1 <pid>`), for a watchdog script or a
  second terminal. (Ctrl-\\, SIGQUIT, also trips, as `signal`: see `loop.StopRequest`. Ctrl-C,
  SIGINT, is the *clean* stop: zero torque and exit status 0.)

These are the software layer. The first layer is hardware: an e-stop that cuts motor power,
and the motor firmware's own CAN timeout (see the README), because neither needs this process
to be alive.
- **File** (`--estop-file PATH`): trips as soon as the file exists (`touch PATH` from another
  shell or a watchdog script).
"""

from __future__ import annotations

import os
import signal


class EStop:
    """Polled once per cycle by the loop; `poll()` returns the reason once any input is active."""

    def __init__(
        self, gpio_pin: int | None = None, file_path: str | None = None, use_signals: bool = True
    ):
        self.reason: str | None = None
        self.file_path = file_path
        self.gpio_pin = gpio_pin
        self._gpio = None
        self._previous_handlers = {}
        self.use_signals = use_signals
        if gpio_pin is not None:
            from RPi import GPIO  # lazily: only on a Pi with a wired e-stop

            GPIO.setmode(GPIO.BCM)
            GPIO.setup(gpio_pin, GPIO.IN, pull_up_down=GPIO.PUD_UP)
            self._gpio = GPIO

    def trigger(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def _on_signal(self, signum, frame) -> None:
        self.trigger(f"signal {signal.Signals(signum).name}")

    def install(self) -> None:
        if not self.use_signals:
            return
        for name in ("SIGUSR1",):
            sig = getattr(signal, name, None)
            if sig is not None:
                self._previous_handlers[sig] = signal.signal(sig, self._on_signal)

    def restore(self) -> None:
        for sig, handler in self._previous_handlers.items():
            signal.signal(sig, handler)
        self._previous_handlers.clear()
        if self._gpio is not None:
            self._gpio.cleanup(self.gpio_pin)
            self._gpio = None

    def poll(self) -> str | None:
        if self.reason is None and self._gpio is not None and self._gpio.input(self.gpio_pin):
            self.trigger(f"GPIO {self.gpio_pin} high (e-stop pressed or wire open)")
        if self.reason is None and self.file_path is not None and os.path.exists(self.file_path):
            self.trigger(f"stop file {self.file_path} exists")
        return self.reason
