"""Motor driver over a python-can virtual bus, with a scripted motor on the other end."""

from __future__ import annotations

import dataclasses
import itertools

import can
import pytest

from hardware_bridge import ak70
from hardware_bridge.encoder import MotorAngleSource
from hardware_bridge.motor import Ak70Motor, MotorNotResponding
from hardware_bridge.motor_config import default_motor_config

CFG = default_motor_config()
_channels = itertools.count()


@pytest.fixture
def buses():
    channel = f"test-motor-{next(_channels)}"
    bridge = can.Bus(interface="virtual", channel=channel)
    motor_side = can.Bus(interface="virtual", channel=channel)
    yield bridge, motor_side
    bridge.shutdown()
    motor_side.shutdown()


def reply(motor_id=1, position=0.1, error=0, arbitration_id=0):
    data = ak70.pack_reply(motor_id, position, 0.0, 0.5, 30.0, error, CFG.limits)
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def drain(bus):
    frames = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        frames.append(bytes(msg.data))
    return frames


class AnsweringBus:
    """The bridge's bus; every sent frame gets a reply from 'the motor' on the other side."""

    def __init__(self, bus, motor_side, answer=True):
        self.bus, self.motor_side, self.answer, self.sent = bus, motor_side, answer, []

    def send(self, msg, timeout=None):
        self.sent.append(bytes(msg.data))
        self.bus.send(msg, timeout)
        if self.answer:
            self.motor_side.send(reply())

    def recv(self, timeout=None):
        return self.bus.recv(timeout)


def test_enable_enters_motor_mode_confirms_and_commands_zero(buses):
    bridge, motor_side = buses
    bus = AnsweringBus(bridge, motor_side)
    motor = Ak70Motor(bus, 1, CFG)
    first = motor.enable(timeout_s=0.2)
    assert first.motor_id == 1
    zero = ak70.pack_torque(0.0, CFG.limits)
    # zero torque before entering: a motor may replay its last command on entering
    assert bus.sent[:3] == [zero, ak70.ENTER_MOTOR_MODE, zero]
    assert motor.enabled


def test_enable_without_reply_raises_and_still_sends_exit(buses):
    bridge, motor_side = buses
    bus = AnsweringBus(bridge, motor_side, answer=False)
    with pytest.raises(MotorNotResponding, match="did not answer"):
        Ak70Motor(bus, 1, CFG).enable(timeout_s=0.02)
    zero = ak70.pack_torque(0.0, CFG.limits)
    assert bus.sent == [zero, ak70.ENTER_MOTOR_MODE, zero, ak70.EXIT_MOTOR_MODE]


def test_poll_keeps_the_newest_reply_and_ignores_other_ids(buses):
    bridge, motor_side = buses
    clock = iter([10.0, 11.0, 12.0]).__next__
    motor = Ak70Motor(bridge, 1, CFG, clock=clock)
    motor_side.send(reply(position=0.1))
    motor_side.send(reply(motor_id=2, position=0.9))  # another motor
    motor_side.send(
        can.Message(arbitration_id=1, data=ak70.pack_torque(1.0), is_extended_id=False)
    )  # a command to motor 1, not a reply
    motor_side.send(can.Message(arbitration_id=0, data=b"\x01\x02", is_extended_id=False))
    motor_side.send(reply(position=0.2))
    assert motor.poll() == 2
    assert motor.latest.position_rad == pytest.approx(0.2, abs=1e-3)
    assert motor.foreign_frames == 3
    assert motor.reply_age_s(12.5) == pytest.approx(1.5)  # newest reply received at t=11
    assert motor.poll() == 0


def test_reply_arbitration_id_from_config(buses):
    bridge, motor_side = buses
    cfg = dataclasses.replace(CFG, reply_arbitration_id=0x10)
    motor = Ak70Motor(bridge, 1, cfg)
    motor_side.send(reply(arbitration_id=0))
    motor_side.send(reply(arbitration_id=0x10, position=0.3))
    assert motor.poll() == 1
    assert motor.latest.position_rad == pytest.approx(0.3, abs=1e-3)


def test_reply_error_code_is_kept(buses):
    bridge, motor_side = buses
    motor = Ak70Motor(bridge, 1, CFG)
    motor_side.send(reply(error=3))
    motor.poll()
    assert motor.latest.error_code == 3


class BrokenBus:
    def __init__(self, fail_send=False, fail_recv=False):
        self.fail_send, self.fail_recv, self.sent = fail_send, fail_recv, []

    def send(self, msg, timeout=None):
        if self.fail_send:
            raise can.CanOperationError("no buffer space")
        self.sent.append(bytes(msg.data))

    def recv(self, timeout=None):
        if self.fail_recv:
            raise can.CanOperationError("bus off")


def test_send_and_receive_errors_are_not_swallowed():
    with pytest.raises(can.CanError):
        Ak70Motor(BrokenBus(fail_send=True), 1, CFG).send_torque(1.0)
    with pytest.raises(can.CanError):
        Ak70Motor(BrokenBus(fail_recv=True), 1, CFG).poll()


def test_disable_sends_zero_then_exit():
    bus = BrokenBus()
    problems = Ak70Motor(bus, 1, CFG).disable()
    assert problems == []
    zero = ak70.pack_torque(0.0, CFG.limits)
    assert bus.sent == [zero, zero, zero, ak70.EXIT_MOTOR_MODE]


def test_disable_reports_loudly_when_nothing_can_be_sent():
    problems = Ak70Motor(BrokenBus(fail_send=True), 1, CFG).disable()
    assert any("EXIT MOTOR MODE WAS NEVER SENT" in p for p in problems)


def test_motor_angle_source_applies_the_joint_mapping(buses):
    bridge, motor_side = buses
    cfg = dataclasses.replace(CFG, direction=-1, zero_offset_deg=10.0)
    motor = Ak70Motor(bridge, 1, cfg, clock=lambda: 5.0)
    source = MotorAngleSource(motor, cfg)
    assert source.read() is None
    motor_side.send(reply(position=0.1))
    motor.poll()
    sample = source.read()
    assert sample.t_s == 5.0
    assert sample.angle_deg == pytest.approx(-5.7296 + 10.0, abs=0.025)  # one LSB
