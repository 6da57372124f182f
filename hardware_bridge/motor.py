"""AK70-10 driver over a python-can `Bus`: thin I/O around the pure codec in `ak70`.

Design choices, against what goes wrong in other drivers:

- no background listener thread: the control loop calls `poll()` each cycle, which drains the
  receive queue without blocking. A receive error raises in the loop, where it becomes a safety
  trip — it is never swallowed by a notifier thread;
- `send_*` never swallow `can.CanError` either: a command that did not leave is a fault;
- the newest reply is kept with its monotonic receive time, so the loop's watchdog sees its age;
- `disable()` sends zero torque first, then exit motor mode, and reports (not raises) what it
  could not send, so shutdown always tries every step.
"""

from __future__ import annotations

import time

import can

from hardware_bridge import ak70
from hardware_bridge.motor_config import MotorConfig


class MotorNotResponding(RuntimeError):
    """The motor did not answer the enter-motor-mode frame."""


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
        if (
            msg.is_remote_frame
            or msg.is_extended_id
            or msg.dlc != 8
            or msg.data[0] != self.motor_id
        ):
            return False
        wanted = self.config.reply_arbitration_id
        if wanted is None:
            # A frame on our own id is a command to this motor (from someone else), not a reply.
            return msg.arbitration_id != self.motor_id
        return msg.arbitration_id == wanted

    def poll(self) -> int:
        """Read every frame waiting on the bus without blocking; keep the newest reply.

        **Returns:** the number of replies from this motor. **Raises:** `can.CanError` on a
        receive error or a CAN error frame.
        """
        n = 0
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return n
            if msg.is_error_frame:
                raise can.CanOperationError(
                    f"CAN error frame received (id 0x{msg.arbitration_id:X})"
                )
            if not self._is_my_reply(msg):
                self.foreign_frames += 1
                continue
            self.latest = ak70.unpack_reply(msg.data, self.config.limits)
            self.latest_t_s = self.clock()
            self.replies += 1
            n += 1

    def reply_age_s(self, now_s: float) -> float:
        return now_s - self.latest_t_s

    # --- lifecycle ---------------------------------------------------------------------------
    def enable(self, timeout_s: float = 0.5, should_abort=lambda: False) -> ak70.Ak70Reply:
        """Enter motor mode, wait for a reply, then command zero torque.

        **Raises:** `MotorNotResponding` if no reply arrives within `timeout_s` (an exit frame is
        sent anyway, in case the motor entered motor mode and only its reply was lost).
        """
        replies_before = self.replies
        self.send_enter()
        deadline = self.clock() + timeout_s
        while self.replies == replies_before and self.clock() < deadline and not should_abort():
            self.poll()
            self.sleep(0.0005)
        if self.replies == replies_before:
            try:
                self.send_exit()
            except can.CanError:
                pass  # already failing; the MotorNotResponding below is the report
            raise MotorNotResponding(
                f"motor {self.motor_id} did not answer enter-motor-mode "
                f"within {timeout_s * 1e3:.0f} ms"
            )
        self.enabled = True
        self.send_torque(0.0)
        return self.latest

    def disable(self, zero_frames: int = 3) -> list[str]:
        """Zero torque (a few times, in case one frame is lost), then exit motor mode.

        **Returns:** a list of problems (empty when every frame was sent). Never raises.
        """
        problems = []
        sent_zero = 0
        for _ in range(zero_frames):
            try:
                self.send_torque(0.0)
                sent_zero += 1
            except Exception as exc:  # noqa: BLE001 - shutdown must try every step
                problems.append(f"zero-torque frame not sent: {exc}")
                self.sleep(0.001)
        exit_sent = False
        for _ in range(3):
            try:
                self.send_exit()
                exit_sent = True
                break
            except Exception as exc:  # noqa: BLE001
                problems.append(f"exit-motor-mode frame not sent: {exc}")
                self.sleep(0.001)
        if not exit_sent:
            problems.append(
                "EXIT MOTOR MODE WAS NEVER SENT: the motor may still hold its last "
                "command; cut motor power"
            )
        elif sent_zero == 0:
            problems.append("no zero-torque frame was sent before exit motor mode")
        self.enabled = False
        return problems
