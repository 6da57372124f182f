"""AK70-10 driver over a python-can `Bus`: thin I/O around the pure codec in `ak70`.

Design choices, against what goes wrong in other drivers:

- no background listener thread: the control loop calls `poll()` each cycle, which drains the
  receive queue without blocking. A receive error raises in the loop, where it becomes a safety
  trip — it is never swallowed by a notifier thread;
- `send_*` never swallow `can.CanError` either: a command that did not leave is a fault;
- the newest reply is kept with its monotonic receive time, so the loop's watchdog sees its age,
  and with the time its bytes last changed, so a replayed (frozen) reply is seen too;
- replies are matched by the motor id in their first data byte, as the reference drivers do, and
  must have the length the config's firmware sends (8, or 6 without temperature and error);
- everything else that arrives is counted by kind, so "the motor did not answer" can say what
  did arrive: other ids, extended-id frames (a motor in servo mode), error frames by class;
- `enable()` sends zero torque *before* enter motor mode: a motor may replay its last command
  on entering;
- `disable()` sends zero torque first, then exit motor mode, and reports (not raises) what it
  could not send, within a bounded time, so shutdown always tries every step and a dead bus
  cannot hang it.
"""

from __future__ import annotations

import collections
import time

import can

from hardware_bridge import ak70
from hardware_bridge.motor_config import MotorConfig


class MotorNotResponding(RuntimeError):
    """The motor did not answer the enter-motor-mode frame."""


# Classes of a SocketCAN error frame, in its arbitration id (linux/can/error.h).
ERROR_FRAME_CLASSES = (
    (0x001, "TX timeout"),
    (0x002, "lost arbitration"),
    (0x004, "controller problem (buffer overflow or error-passive)"),
    (0x008, "protocol violation"),
    (0x010, "transceiver problem"),
    (0x020, "no ACK (nothing on the bus acknowledges: power, wiring, termination, bitrate)"),
    (0x040, "bus off"),
    (0x080, "bus error"),
    (0x100, "controller restarted"),
)


def describe_error_frame(arbitration_id: int) -> str:
    """Human names of the classes set in an error frame's id."""
    names = [name for bit, name in ERROR_FRAME_CLASSES if arbitration_id & bit]
    return ", ".join(names) or f"unclassified (id 0x{arbitration_id:X})"


class BusObservations:
    """What arrived on the bus that was not a reply from this motor, counted by kind."""

    def __init__(self):
        self.other_ids = collections.Counter()  # first data byte (motor id) -> frames
        self.extended_ids = collections.Counter()  # arbitration id -> frames
        self.error_classes = collections.Counter()  # class description -> frames
        self.wrong_length = collections.Counter()  # data length -> frames from our id
        self.own_commands = 0  # frames on our own id: another sender commanding this motor

    def summary(self, motor_id: int, reply_bytes: int) -> str:
        parts = []
        if self.wrong_length:
            lengths = ", ".join(f"{n} bytes x{c}" for n, c in sorted(self.wrong_length.items()))
            parts.append(
                f"frames from motor id {motor_id} with the wrong length ({lengths}; the motor "
                f"config's firmware sends {reply_bytes}: pick the config for this firmware)"
            )
        if self.extended_ids:
            ids = ", ".join(f"0x{i:X} x{c}" for i, c in self.extended_ids.most_common(3))
            parts.append(
                f"extended-id frames ({ids}): the motor is in servo mode; switch it to MIT mode "
                "with the vendor's tool"
            )
        if self.other_ids:
            ids = ", ".join(f"{i} x{c}" for i, c in self.other_ids.most_common(3))
            parts.append(f"replies from other motor ids ({ids}): check --motor-id")
        if self.error_classes:
            kinds = ", ".join(f"{k} x{c}" for k, c in self.error_classes.most_common(3))
            parts.append(f"CAN error frames ({kinds})")
        if self.own_commands:
            parts.append(f"{self.own_commands} frames on id {motor_id} from another sender")
        if not parts:
            return "nothing arrived on the bus (check motor power, wiring, termination, bitrate)"
        return "what arrived: " + "; ".join(parts)


class Ak70Motor:
    """One AK70-10 in MIT mode on `bus`, addressed by `motor_id` (standard 11-bit id).

    Torques here are motor torques; the joint direction is applied by the caller.
    """

    def __init__(
        self,
        bus: can.BusABC,
        motor_id: int,
        config: MotorConfig,
        clock=time.monotonic,
        send_timeout_s: float = 0.001,
        sleep=time.sleep,
    ):
        self.bus = bus
        self.motor_id = int(motor_id)
        self.config = config
        self.clock = clock
        self.sleep = sleep
        self.send_timeout_s = send_timeout_s
        self.latest: ak70.Ak70Reply | None = None
        self.latest_t_s: float = -float("inf")
        self.replies = 0
        self.foreign_frames = 0  # frames on the bus that are not replies from this motor
        self.observed = BusObservations()
        self.latest_data: bytes | None = None
        self.changed_t_s: float = -float("inf")  # when the reply's bytes last changed
        self.enabled = False

    # --- sending -----------------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        msg = can.Message(arbitration_id=self.motor_id, data=data, is_extended_id=False)
        self.bus.send(msg, timeout=self.send_timeout_s)

    def send_torque(self, torque_nm: float) -> None:
        """Stream one pure torque command (p = v = Kp = Kd = 0). Raises `can.CanError`."""
        self._send(ak70.pack_torque(torque_nm, self.config.limits))

    def send_enter(self) -> None:
        self._send(ak70.ENTER_MOTOR_MODE)

    def send_exit(self) -> None:
        self._send(ak70.EXIT_MOTOR_MODE)

    def send_set_zero(self) -> None:
        """Make the current position zero. The motor goes quiet for about 0.5–1.5 s."""
        self._send(ak70.SET_ZERO)

    # --- receiving ---------------------------------------------------------------------------
    def _is_my_reply(self, msg: can.Message) -> bool:
        if msg.is_remote_frame:
            return False
        if msg.is_extended_id:
            self.observed.extended_ids[msg.arbitration_id] += 1
            return False
        if msg.dlc < 1:
            return False
        if msg.data[0] != self.motor_id:
            self.observed.other_ids[msg.data[0]] += 1
            return False
        wanted = self.config.reply_arbitration_id
        if wanted is None and msg.arbitration_id == self.motor_id:
            # A frame on our own id is a command to this motor (from someone else), not a reply.
            self.observed.own_commands += 1
            return False
        if wanted is not None and msg.arbitration_id != wanted:
            return False
        if msg.dlc != self.config.reply_bytes:
            self.observed.wrong_length[msg.dlc] += 1
            return False
        return True

    def poll(self, raise_on_error_frame: bool = True) -> int:
        """Read every frame waiting on the bus without blocking; keep the newest reply.

        **Returns:** the number of replies from this motor. **Raises:** `can.CanError` on a
        receive error or (unless `raise_on_error_frame` is false) a CAN error frame.
        """
        n = 0
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return n
            if msg.is_error_frame:
                kind = describe_error_frame(msg.arbitration_id)
                self.observed.error_classes[kind] += 1
                if raise_on_error_frame:
                    raise can.CanOperationError(f"CAN error frame received: {kind}")
                continue
            if not self._is_my_reply(msg):
                self.foreign_frames += 1
                continue
            data = bytes(msg.data)
            now = self.clock()
            if data != self.latest_data:
                self.latest_data = data
                self.changed_t_s = now
            self.latest = ak70.unpack_reply(data, self.config.limits, self.config.reply_bytes)
            self.latest_t_s = now
            self.replies += 1
            n += 1

    def reply_age_s(self, now_s: float) -> float:
        return now_s - self.latest_t_s

    def reply_unchanged_s(self, now_s: float) -> float:
        """How long the newest reply's bytes have been the same (0 before any reply)."""
        return 0.0 if self.latest_data is None else now_s - self.changed_t_s

    # --- lifecycle ---------------------------------------------------------------------------
    def enable(self, timeout_s: float = 0.5, should_abort=lambda: False) -> ak70.Ak70Reply:
        """Zero torque, enter motor mode, wait for a reply, then command zero torque again.

        **Raises:** `MotorNotResponding` if no reply arrives within `timeout_s`, saying what did
        arrive (an exit frame is sent anyway, in case the motor entered motor mode and only its
        reply was lost).
        """
        replies_before = self.replies
        self.send_torque(0.0)
        self.send_enter()
        self.enabled = True  # from here on, whatever happens, disable() must run
        deadline = self.clock() + timeout_s
        while self.replies == replies_before and self.clock() < deadline and not should_abort():
            self.poll(raise_on_error_frame=False)
            self.sleep(0.0005)
        if self.replies == replies_before:
            for problem in self.disable(zero_frames=1):
                self.observed.error_classes[problem] += 1
            raise MotorNotResponding(
                f"motor {self.motor_id} did not answer enter-motor-mode within "
                f"{timeout_s * 1e3:.0f} ms; "
                f"{self.observed.summary(self.motor_id, self.config.reply_bytes)}"
            )
        self.send_torque(0.0)
        return self.latest

    def disable(self, zero_frames: int = 3, budget_s: float = 0.25) -> list[str]:
        """Zero torque (a few times, in case one frame is lost), then exit motor mode.

        Every attempt is bounded by the send timeout, and all of them by `budget_s`, so a bus
        that refuses every frame (bus-off, unplugged adapter) ends this in well under a second.

        **Returns:** a list of problems (empty when every frame was sent). Never raises.
        """
        problems = []
        sent_zero = 0
        deadline = time.monotonic() + budget_s  # wall time, even on a simulated clock
        for _ in range(zero_frames):
            try:
                self.send_torque(0.0)
                sent_zero += 1
            except Exception as exc:  # noqa: BLE001 - shutdown must try every step
                problems.append(f"zero-torque frame not sent: {exc}")
                if time.monotonic() > deadline:
                    break
                self.sleep(0.001)
        exit_sent = False
        for _ in range(3):
            try:
                self.send_exit()
                exit_sent = True
                break
            except Exception as exc:  # noqa: BLE001
                problems.append(f"exit-motor-mode frame not sent: {exc}")
                if time.monotonic() > deadline:
                    break
                self.sleep(0.001)
        if sent_zero == 0:
            problems.append("ZERO TORQUE WAS NEVER SENT: the motor may still hold its last torque")
        if not exit_sent:
            problems.append(
                "EXIT MOTOR MODE WAS NEVER SENT: the motor may still hold its last "
                "command; CUT MOTOR POWER NOW"
            )
        self.enabled = False
        return problems
