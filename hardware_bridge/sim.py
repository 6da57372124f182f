"""Simulated AK70-10 on python-can's `virtual` interface, driving a pendulum leg with a "person".

`hardware_bridge run PROFILE --sim` builds this instead of opening socketcan; everything else —
driver, codec, loop, safety, log — is the code that runs on the Pi. The simulated motor runs in its
own thread with its own virtual bus, like a real motor on the other end of the cable: it decodes
every frame with the same codec, answers each command after a small latency (default 0.3 ms), and
integrates the leg between frames with the torque it was last commanded (zero-order hold).

Leg plant (the repository's docs/models.md): pendulum I·θ̈ = −m·g·L·sin θ + τ_person + τ_motor +
τ_bumpers with g = 9.8 m/s², L = 0.365 m, m = 12.88 kg, I = m·L², rig bumpers at −20° and +30°
(stiff one-sided spring-dampers). The person is a PD (with inertia and gravity feed-forward)
tracking θ_ref(t) = 5° − 25°·cos(π·f·t): −20° → +30° in one forward swing of 1/f seconds, f = the
profile's `frequency_hz`, and back.

Fault injection, `--sim-fault KIND@SECONDS` (seconds after enter-motor-mode):

- `reply-timeout`: the motor stops answering;  - `motor-error`: replies carry error code 2;
- `over-temperature`: reported temperature jumps 15 °C above the config's limit;
- `angle-out-of-range`: the reported angle drifts away at 1000 deg/s (not a jump);
- `encoder-jump`: the reported angle jumps by +20°;
- `send-failure`: one `send` of the bridge's bus raises `can.CanOperationError` (like ENOBUFS);
- `bus-off`: from then on *every* `send` raises (the controller went bus-off, the adapter was
  unplugged): not even zero torque or exit motor mode can reach the motor;
- `frozen`: replies keep coming but repeat the last one, byte for byte;
- `estop`: the emergency stop fires (SIGUSR1 to this process, the real signal path).

The motor itself is not ideal, so that the measured torque is not a copy of the command: the
torque follows the command through a first-order lag (`torque_lag_s`, 1 ms by default), the
gearbox has Coulomb and viscous friction (`friction_nm`, `viscous_nm_s_rad`), and the real torque
constant differs from the firmware's by `torque_constant_error` (+5 %): the reply reports the
firmware's estimate (the lagged command), while the leg gets (1 + error) times it, less friction.
`reply_bytes=6` sends the short reply (no temperature, no error) of some firmware.

Clock, `--sim-clock`: `wall` (default) runs at the set rate in real time, as on the Pi;
`simulated` runs the same loop on `SimulatedClock`, where time moves only by the loop's waits and
a fixed cost per clock read. Such a run is reproducible to the cycle whatever the host's load, and
takes only the loop's computing time (on a 2-core x86_64, 20 s of leg in about 3 s).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time

import can

from hardware_bridge import ak70
from hardware_bridge.errors import BadInputError
from hardware_bridge.motor_config import MotorConfig

FAULT_KINDS = (
    "reply-timeout",
    "motor-error",
    "over-temperature",
    "angle-out-of-range",
    "encoder-jump",
    "send-failure",
    "estop",
    "bus-off",
    "frozen",
)
SIM_MOTOR_ERROR_CODE = 2  # "over current" in the AK70-10 table


@dataclasses.dataclass(frozen=True)
class SimFault:
    kind: str
    at_s: float


def parse_sim_fault(text: str) -> SimFault:
    """`KIND@SECONDS` → `SimFault`; raise `BadInputError` naming `--sim-fault`."""
    kind, sep, at = text.partition("@")
    if kind not in FAULT_KINDS:
        raise BadInputError(
            "--sim-fault", f"unknown fault kind {kind!r} (expected one of {', '.join(FAULT_KINDS)})"
        )
    try:
        at_s = float(at) if sep else math.nan
    except ValueError:
        at_s = math.nan
    if not (math.isfinite(at_s) and at_s >= 0.0):
        raise BadInputError("--sim-fault", f"{text!r}: expected KIND@SECONDS with SECONDS >= 0")
    return SimFault(kind, at_s)


@dataclasses.dataclass(frozen=True)
class MotorModelParams:
    """How the simulated motor differs from an ideal torque source."""

    torque_lag_s: float = 0.001
    friction_nm: float = 0.1  # Coulomb, at the output
    viscous_nm_s_rad: float = 0.02
    torque_constant_error: float = 0.05  # real / firmware torque constant − 1
    reply_bytes: int = 8
    temperature_c: float = 35.0


@dataclasses.dataclass(frozen=True)
class LegPlantParams:
    g_m_s2: float = 9.8
    length_m: float = 0.365
    mass_kg: float = 12.88
    bumper_min_deg: float = -20.0
    bumper_max_deg: float = 30.0
    bumper_stiffness_nm_rad: float = 3000.0
    bumper_damping_nm_s_rad: float = 30.0
    person_low_deg: float = -20.0
    person_high_deg: float = 30.0
    person_kp_nm_rad: float = 300.0
    person_kd_nm_s_rad: float = 30.0
    substep_s: float = 0.00025

    @property
    def inertia_kg_m2(self) -> float:
        return self.mass_kg * self.length_m**2


class LegPlant:
    """Pendulum leg + swinging person + bumpers, integrated with semi-implicit Euler substeps."""

    def __init__(self, params: LegPlantParams, frequency_hz: float, theta0_deg: float = -20.0):
        self.p = params
        self.frequency_hz = frequency_hz
        self.t_s = 0.0
        self.theta_rad = math.radians(theta0_deg)
        self.omega_rad_s = 0.0

    def reference(self, t_s: float) -> tuple[float, float, float]:
        mid = math.radians(0.5 * (self.p.person_low_deg + self.p.person_high_deg))
        amp = math.radians(0.5 * (self.p.person_high_deg - self.p.person_low_deg))
        w = math.pi * self.frequency_hz
        c, s = math.cos(w * t_s), math.sin(w * t_s)
        return mid - amp * c, amp * w * s, amp * w * w * c

    def person_torque_nm(self, t_s: float) -> float:
        p = self.p
        ref, dref, ddref = self.reference(t_s)
        return (
            p.inertia_kg_m2 * ddref
            + p.mass_kg * p.g_m_s2 * p.length_m * math.sin(ref)
            + p.person_kp_nm_rad * (ref - self.theta_rad)
            + p.person_kd_nm_s_rad * (dref - self.omega_rad_s)
        )

    def bumper_torque_nm(self) -> float:
        p = self.p
        lo, hi = math.radians(p.bumper_min_deg), math.radians(p.bumper_max_deg)
        if self.theta_rad < lo:
            return p.bumper_stiffness_nm_rad * (lo - self.theta_rad) - (
                p.bumper_damping_nm_s_rad * min(self.omega_rad_s, 0.0)
            )
        if self.theta_rad > hi:
            return -p.bumper_stiffness_nm_rad * (self.theta_rad - hi) - (
                p.bumper_damping_nm_s_rad * max(self.omega_rad_s, 0.0)
            )
        return 0.0

    def advance(self, t_to_s: float, motor_torque_nm: float) -> None:
        p = self.p
        while self.t_s < t_to_s:
            h = min(p.substep_s, t_to_s - self.t_s)
            torque = (
                -p.mass_kg * p.g_m_s2 * p.length_m * math.sin(self.theta_rad)
                + self.person_torque_nm(self.t_s)
                + motor_torque_nm
                + self.bumper_torque_nm()
            )
            self.omega_rad_s += h * torque / p.inertia_kg_m2
            self.theta_rad += h * self.omega_rad_s
            self.t_s += h


class SimulatedAk70:
    """The motor's side of the cable, in a thread, on its own `virtual` bus."""

    def __init__(
        self,
        channel: str,
        motor_id: int,
        config: MotorConfig,
        plant: LegPlant,
        faults=(),
        latency_s: float = 0.0003,
        temperature_c: float | None = None,
        reply_arbitration_id: int = 0,
        on_estop=None,
        clock=time.monotonic,
        threaded: bool = True,
        model: MotorModelParams = MotorModelParams(),
    ):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.motor_id = motor_id
        self.config = config
        self.limits = config.limits
        self.plant = plant
        self.faults = tuple(faults)
        self.latency_s = latency_s
        self.model = model
        self.temperature_c = model.temperature_c if temperature_c is None else temperature_c
        self.firmware_torque_nm = 0.0  # the lagged command: what the firmware believes it applies
        self._frozen_data = None
        self.reply_arbitration_id = reply_arbitration_id
        self.on_estop = on_estop
        self.clock = clock
        self.zero_torque_code = ak70.float_to_uint(0.0, self.limits.torque_nm, ak70.TORQUE_BITS)

        self.motor_mode = False
        self.t_enter = None  # clock time of the first enter-motor-mode frame
        self.t_plant0 = None
        self.torque_nm = 0.0
        self.command = ak70.Ak70Command(0.0, 0.0, 0.0, 0.0, 0.0)
        self.position_offset_rad = 0.0
        self.quiet_until = -math.inf
        self.fired = {}  # kind -> time (s after enter) it took effect
        self.report = {
            "frames_received": 0,
            "commands_received": 0,
            "replies_sent": 0,
            "enter_received": 0,
            "exit_received": 0,
            "zero_received": 0,
            "commands_after_exit": 0,
            "exit_t_s": None,
            "last_torque_before_exit_nm": None,
            "last_torque_code_before_exit": None,
            "zero_torque_frames_before_exit": 0,
            "first_zero_torque_after_fault_t_s": None,
            "faults": [],
            "max_torque_received_nm": 0.0,
            "errors": [],
        }
        self._zero_run = 0
        self.threaded = threaded
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-ak70", daemon=True)

    # --- thread ------------------------------------------------------------------------------
    def start(self) -> SimulatedAk70:
        if self.threaded:
            self._thread.start()
        return self

    def service(self) -> None:
        """Handle every frame waiting on the motor's bus (the synchronous mode's step)."""
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self._handle(msg)

    def stop(self, timeout_s: float = 2.0) -> dict:
        """Handle every frame already sent, stop the thread, close the bus; return the report."""
        self._stop.set()
        if self.threaded:
            self._thread.join(timeout_s)
        else:
            self.service()
        self.bus.shutdown()
        self.report["faults"] = [
            {"kind": f.kind, "at_s": f.at_s, "fired_s": self.fired.get(f.kind)} for f in self.faults
        ]
        return self.report

    def _run(self) -> None:
        try:
            while True:
                msg = self.bus.recv(timeout=0.0 if self._stop.is_set() else 0.02)
                if msg is None:
                    if self._stop.is_set():
                        return
                    continue
                self._handle(msg)
        except Exception as exc:  # noqa: BLE001 - reported, and the bridge sees replies stop
            self.report["errors"].append(repr(exc))

    # --- the motor ---------------------------------------------------------------------------
    def _since_enter(self, now: float) -> float | None:
        return None if self.t_enter is None else now - self.t_enter

    def _active(self, kind: str, since: float | None) -> bool:
        for fault in self.faults:
            if fault.kind == kind and since is not None and since >= fault.at_s:
                self.fired.setdefault(kind, since)
                return True
        return False

    def _target_torque_nm(self) -> float:
        if not self.motor_mode:
            return 0.0
        c = self.command
        pos = self.plant.theta_rad * self.config.direction - self.position_offset_rad
        vel = self.plant.omega_rad_s * self.config.direction
        target = c.kp * (c.position_rad - pos) + c.kd * (c.velocity_rad_s - vel) + c.torque_nm
        return min(max(target, self.limits.torque_nm.lo), self.limits.torque_nm.hi)

    def _advance_plant(self, now: float) -> None:
        if self.t_plant0 is None:
            self.t_plant0 = now
        m, plant = self.model, self.plant
        t_to = now - self.t_plant0
        while plant.t_s < t_to:
            h = min(plant.p.substep_s, t_to - plant.t_s)
            target = self._target_torque_nm()
            if m.torque_lag_s > 0.0:
                self.firmware_torque_nm += (target - self.firmware_torque_nm) * (
                    1.0 - math.exp(-h / m.torque_lag_s)
                )
            else:
                self.firmware_torque_nm = target
            omega = plant.omega_rad_s
            friction = m.friction_nm * math.tanh(omega / 0.05) + m.viscous_nm_s_rad * omega
            joint = (
                self.config.direction * (1.0 + m.torque_constant_error) * self.firmware_torque_nm
                - friction
            )
            plant.advance(plant.t_s + h, joint)
        self.torque_nm = self.firmware_torque_nm

    def _handle(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.motor_id or msg.dlc != 8:
            return
        now = self.clock()
        self.report["frames_received"] += 1
        data = bytes(msg.data)
        self._advance_plant(now)
        kind = ak70.special_frame_kind(data)
        since = self._since_enter(now)
        if kind == "enter":
            self.report["enter_received"] += 1
            self.motor_mode = True
            if self.t_enter is None:
                self.t_enter = now
        elif kind == "exit":
            self.report["exit_received"] += 1
            if self.report["exit_t_s"] is None:
                self.report["exit_t_s"] = since
                self.report["zero_torque_frames_before_exit"] = self._zero_run
            self.motor_mode = False
            self.command = ak70.Ak70Command(0.0, 0.0, 0.0, 0.0, 0.0)
        elif kind == "zero":
            self.report["zero_received"] += 1
            pos = self.plant.theta_rad * self.config.direction
            self.position_offset_rad = pos
            self.quiet_until = now + 0.5
            return
        else:
            self._on_command(data, since)
            if not self.motor_mode:
                return  # a motor outside motor mode ignores commands
        if self.estop_due(since):
            self.on_estop()
        self._reply(now, since)

    def estop_due(self, since) -> bool:
        return (
            self.on_estop is not None and "estop" not in self.fired and self._active("estop", since)
        )

    def _on_command(self, data: bytes, since) -> None:
        self.report["commands_received"] += 1
        if self.report["exit_received"]:
            self.report["commands_after_exit"] += 1
        if not self.motor_mode:
            return
        self.command = ak70.unpack_command(data, self.limits)
        code = ((data[6] & 0xF) << 8) | data[7]
        self._zero_run = self._zero_run + 1 if code == self.zero_torque_code else 0
        self.report["last_torque_before_exit_nm"] = self.command.torque_nm
        self.report["last_torque_code_before_exit"] = code
        self.report["max_torque_received_nm"] = max(
            self.report["max_torque_received_nm"], abs(self.command.torque_nm)
        )
        if (
            code == self.zero_torque_code
            and self.fired
            and self.report["first_zero_torque_after_fault_t_s"] is None
        ):
            self.report["first_zero_torque_after_fault_t_s"] = since

    def _reply(self, now: float, since) -> None:
        if now < self.quiet_until or self._active("reply-timeout", since):
            return
        if self._frozen_data is not None:
            self._send_reply(self._frozen_data)
            return
        position = self.plant.theta_rad * self.config.direction - self.position_offset_rad
        if self._active("encoder-jump", since):
            position += math.radians(20.0)
        if self._active("angle-out-of-range", since):
            drift = since - self.fired["angle-out-of-range"]
            position += math.radians(1000.0 * drift)
        error = SIM_MOTOR_ERROR_CODE if self._active("motor-error", since) else 0
        temperature = self.temperature_c
        if self._active("over-temperature", since):
            temperature = self.config.temperature_limit_c + 15.0
        data = ak70.pack_reply(
            self.motor_id,
            position,
            self.plant.omega_rad_s * self.config.direction,
            self.torque_nm,
            temperature,
            error,
            self.limits,
            self.model.reply_bytes,
        )
        if self._active("frozen", since):
            self._frozen_data = data
        self._send_reply(data)

    def _send_reply(self, data: bytes) -> None:
        if self.latency_s > 0 and self.threaded:
            time.sleep(self.latency_s)
        self.bus.send(
            can.Message(arbitration_id=self.reply_arbitration_id, data=data, is_extended_id=False)
        )
        self.report["replies_sent"] += 1


class SimulatedClock:
    """Time for `--sim-clock simulated`: a callable like `time.monotonic`, with its own `sleep`.

    Each read costs `read_cost_s`, so a loop that polls the clock (the loop's final busy-wait
    before a tick, a reply deadline) always moves on; `sleep` advances time at once.
    """

    def __init__(self, read_cost_s: float = 1e-6):
        self.read_cost_s = read_cost_s
        self.t_s = 0.0

    def __call__(self) -> float:
        self.t_s += self.read_cost_s
        return self.t_s

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            self.t_s += seconds


class SimBus:
    """The bridge's bus in `--sim`: the real `virtual` bus, plus two things a cable cannot do.

    - With a synchronous simulated motor (`threaded=False`), each `send` lets the motor handle the
      frame at once, so its reply is waiting on the bus at the next poll — deterministic, and no
      second thread competing for the interpreter on a loaded machine.
    - The `send-failure` fault: one `send` raises `can.CanOperationError`; the `bus-off` fault:
      every `send` from then on raises.

    Everything else is passed through to the wrapped bus untouched.
    """

    def __init__(
        self,
        bus: can.BusABC,
        sim_motor: SimulatedAk70 | None = None,
        fail_at_s: float | None = None,
        clock=time.monotonic,
        bus_off_at_s: float | None = None,
    ):
        self._bus = bus
        self.sim_motor = sim_motor
        self.fail_at_s = fail_at_s
        self.bus_off_at_s = bus_off_at_s
        self.clock = clock
        self.t_enter = None
        self.failed = False
        self.refused = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self.clock()
        if self.t_enter is None and bytes(msg.data) == ak70.ENTER_MOTOR_MODE:
            self.t_enter = now
        if (
            self.fail_at_s is not None
            and not self.failed
            and self.t_enter is not None
            and now - self.t_enter >= self.fail_at_s
        ):
            self.failed = True
            raise can.CanOperationError("simulated send failure (like ENOBUFS: tx queue full)")
        if (
            self.bus_off_at_s is not None
            and self.t_enter is not None
            and now - self.t_enter >= self.bus_off_at_s
        ):
            self.refused += 1
            raise can.CanOperationError("simulated bus-off: the CAN controller sends nothing")
        self._bus.send(msg, timeout)
        if self.sim_motor is not None and not self.sim_motor.threaded:
            self.sim_motor.service()

    def __getattr__(self, name):
        return getattr(self._bus, name)


def virtual_channel_name() -> str:
    return f"hardware_bridge-sim-{os.getpid()}-{time.monotonic_ns()}"


def write_report(path, report: dict) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(report, f, indent=1)
