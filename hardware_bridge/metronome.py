"""The metronome: a beat at every swing reversal, every 1/`frequency_hz` s from the loop's start.

A forward swing lasts 1/f s at the profile's frequency f (DESIGN §2), so beats at t = k/f mark
the reversals the subject swings to (paper §2.3.3: "a metronome was used to promote the subject
to swing at the desired frequency"). Beat k falls in the first cycle that starts no earlier than
half a control period before k/f, so every logged beat is within half a cycle (plus the cycle's
lateness) of its time; after a stall longer than a beat period the missed beats are skipped,
not sounded in a burst, like the loop's own ticks.

`step_beat` is the pure schedule. The outputs are the shell; the control loop calls
`output.beat(t_s)` in the cycle a beat is due and `output.cycle(t_s)` in every cycle, and neither
may block:

- `none`: nothing (the `beat` column of the log still marks the schedule);
- `sound`: a click through the Pi's audio output with `aplay` (alsa-utils, part of Raspberry Pi
  OS). The loop only puts a token in a queue; a worker thread of normal priority (started before
  the loop goes SCHED_FIFO) spawns the player and never waits for it. With `--sim` the sound
  falls back to `none` with a note: a simulated clock runs faster than the beat could be heard,
  and a test machine has no audio output;
- `gpio:PIN` (BCM numbering): a buzzer driven by the pin, set high in the beat's cycle and low
  `pulse_s` later by the loop itself (an `RPi.GPIO` output is a register write, microseconds).
"""

from __future__ import annotations

import dataclasses
import math
import queue
import shutil
import subprocess
import tempfile
import threading
import wave
from pathlib import Path

import numpy as np

from hardware_bridge.errors import BadInputError

KINDS = ("sound", "gpio:PIN", "none")
CLICK_RATE_HZ = 22050
CLICK_S = 0.03
CLICK_TONE_HZ = 1500.0
MAX_PLAYERS = 4  # a player that hangs must not pile up processes beat after beat
GPIO_PULSE_S = 0.05


@dataclasses.dataclass(frozen=True)
class BeatState:
    """Index of the next beat due."""

    next_index: int = 0


def step_beat(
    state: BeatState, t_s: float, beat_period_s: float, cycle_s: float
) -> tuple[BeatState, bool]:
    """Whether a beat falls in the cycle that starts at `t_s` (s since the loop started).

    **Arguments:** the state, the cycle's start `t_s`, the beat period 1/f and the control
    period. **Returns:** the next state and True in the cycle of a beat.
    """
    half = 0.5 * cycle_s
    if t_s < state.next_index * beat_period_s - half:
        return state, False
    latest = math.floor((t_s + half) / beat_period_s)
    return BeatState(latest + 1), True


@dataclasses.dataclass(frozen=True)
class MetronomeSpec:
    kind: str  # "none", "sound" or "gpio"
    pin: int | None = None

    def __str__(self) -> str:
        return f"gpio:{self.pin}" if self.kind == "gpio" else self.kind


def parse_metronome(text: str) -> MetronomeSpec:
    """`sound`, `gpio:PIN` or `none` → a spec; anything else is bad input naming `--metronome`."""
    kind, sep, pin = str(text).partition(":")
    if kind in ("none", "sound") and not sep:
        return MetronomeSpec(kind)
    if kind == "gpio" and sep:
        try:
            number = int(pin)
        except ValueError:
            number = -1
        if 0 <= number <= 27:
            return MetronomeSpec("gpio", number)
        raise BadInputError("--metronome", f"gpio:PIN needs a BCM pin 0..27, got {text!r}")
    raise BadInputError("--metronome", f"expected {', '.join(KINDS)}, got {text!r}")


class NoMetronome:
    problems: tuple[str, ...] = ()

    def beat(self, t_s: float) -> None:
        pass

    def cycle(self, t_s: float) -> None:
        pass

    def close(self) -> None:
        pass


def write_click(path: Path) -> Path:
    """A short decaying tone as 16-bit mono WAV: what `aplay` plays at each beat."""
    t = np.arange(round(CLICK_S * CLICK_RATE_HZ)) / CLICK_RATE_HZ
    wave_form = np.sin(2 * np.pi * CLICK_TONE_HZ * t) * np.exp(-t / (CLICK_S / 4))
    samples = np.round(0.8 * 32767 * wave_form).astype("<i2")
    with wave.open(str(path), "wb") as f:
        f.setnchannels(1)
        f.setsampwidth(2)
        f.setframerate(CLICK_RATE_HZ)
        f.writeframes(samples.tobytes())
    return path


class SoundMetronome:
    """Clicks through `aplay`, spawned by a worker thread so the loop never waits on a process."""

    def __init__(self, player: str | None = None):
        self.player = player or shutil.which("aplay")
        if self.player is None:
            raise BadInputError(
                "--metronome",
                "sound needs aplay (alsa-utils) on the PATH; use gpio:PIN for a buzzer, or none",
            )
        self._dir = tempfile.TemporaryDirectory(prefix="hardware_bridge_click_")
        self.wav = write_click(Path(self._dir.name) / "click.wav")
        self.problems: list[str] = []
        self.beats = 0
        self._children: list[subprocess.Popen] = []
        self._queue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="bridge-metronome", daemon=True)
        self._thread.start()

    def beat(self, t_s: float) -> None:
        self._queue.put(t_s)

    def cycle(self, t_s: float) -> None:
        pass

    def _run(self) -> None:
        while self._queue.get() is not None:
            self._children = [c for c in self._children if c.poll() is None]
            if len(self._children) >= MAX_PLAYERS:
                self._note(f"{len(self._children)} players still running: beat not sounded")
                continue
            try:
                self._children.append(
                    subprocess.Popen(
                        [self.player, "-q", str(self.wav)],
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                )
                self.beats += 1
            except OSError as exc:
                self._note(f"cannot start {self.player}: {exc}")

    def _note(self, problem: str) -> None:
        if problem not in self.problems:
            self.problems.append(problem)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(2.0)
        for child in self._children:
            if child.poll() is None:
                child.terminate()
        self._dir.cleanup()


class GpioMetronome:
    """A buzzer on a BCM pin: high in the beat's cycle, low `pulse_s` later, both set by the loop."""

    def __init__(self, pin: int, pulse_s: float = GPIO_PULSE_S):
        try:
            from RPi import GPIO  # lazily: only on a Pi with a buzzer wired
        except ImportError as exc:
            raise BadInputError("--metronome", f"gpio:{pin} needs RPi.GPIO: {exc}") from None
        self.problems: tuple[str, ...] = ()
        self._gpio, self.pin, self.pulse_s = GPIO, pin, pulse_s
        self._off_at_s: float | None = None
        GPIO.setmode(GPIO.BCM)
        GPIO.setup(pin, GPIO.OUT, initial=GPIO.LOW)

    def beat(self, t_s: float) -> None:
        self._gpio.output(self.pin, self._gpio.HIGH)
        self._off_at_s = t_s + self.pulse_s

    def cycle(self, t_s: float) -> None:
        if self._off_at_s is not None and t_s >= self._off_at_s:
            self._gpio.output(self.pin, self._gpio.LOW)
            self._off_at_s = None

    def close(self) -> None:
        self._gpio.output(self.pin, self._gpio.LOW)
        self._gpio.cleanup(self.pin)


def open_metronome(spec: MetronomeSpec, simulated: bool, estop_pin: int | None = None):
    """The output for `spec`, and a note for the operator (None when there is nothing to say)."""
    if spec.kind == "none":
        return NoMetronome(), None
    if spec.kind == "sound":
        if simulated:
            return NoMetronome(), "metronome: sound falls back to none with --sim (beats logged)"
        return SoundMetronome(), None
    if spec.pin == estop_pin:
        raise BadInputError("--metronome", f"gpio:{spec.pin} is the e-stop pin")
    return GpioMetronome(spec.pin), None
