"""Hard caps in the motor config: shipped configs, flags that can only narrow, and the driver's
report of what arrived when the motor does not answer."""

from __future__ import annotations

import json

import can
import pytest
from bridge_helpers import DISMM
from test_cli import one_line

from hardware_bridge import ak70
from hardware_bridge.cli import main, parse_run_options
from hardware_bridge.jsonfile import validate_against
from hardware_bridge.limits import resolve_limits
from hardware_bridge.motor import Ak70Motor, MotorNotResponding
from hardware_bridge.motor_config import (
    MOTOR_CONFIG_SCHEMA_PATH,
    SHIPPED_MOTOR_CONFIGS,
    load_motor_config,
    motor_config_path,
)
from hardware_bridge.profile import load_profile

SCHEMA = json.loads(MOTOR_CONFIG_SCHEMA_PATH.read_text())


@pytest.mark.parametrize("name", SHIPPED_MOTOR_CONFIGS)
def test_shipped_configs_validate_and_cite_their_sources(name):
    path = motor_config_path(name)
    doc = json.loads(path.read_text())
    validate_against(SCHEMA, doc)
    assert any("MIT" in s and "TMotorCANControl" in s for s in doc["sources"])
    assert any("datasheet" in s for s in doc["sources"])
    cfg = load_motor_config(name)
    assert cfg.caps.continuous_torque_nm < cfg.caps.peak_torque_nm <= cfg.max_torque_nm


def test_ak70_10_caps_from_the_datasheet():
    caps = load_motor_config().caps
    assert caps.continuous_torque_nm == 8.3 and caps.peak_torque_nm == 24.8


# flag, a value beyond the shipped AK70-10 cap
LOOSER = [
    ("--max-torque", "24.9"),
    ("--max-torque-rate", "300"),
    ("--reply-timeout-ms", "31"),
    ("--angle-min-deg", "-31"),
    ("--angle-max-deg", "41"),
    ("--start-min-deg", "-26"),
    ("--start-max-deg", "11"),
    ("--temperature-limit-c", "81"),
    ("--continuous-torque-nm", "8.4"),
    ("--max-speed-deg-s", "721"),
]


@pytest.mark.parametrize("flag, value", LOOSER)
def test_every_cap_refuses_a_looser_flag(flag, value, tmp_path, capsys):
    log = tmp_path / "l.csv"
    argv = ["run", str(DISMM), "--sim", "--duration", "0.1", "--log", str(log), f"{flag}={value}"]
    assert main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"hardware_bridge: error: {flag}:") and "beyond the cap" in line
    assert not log.exists()


def test_narrower_flags_apply():
    cfg, prof = load_motor_config(), load_profile(DISMM)
    opts = parse_run_options(
        [DISMM, "--max-torque", "5", "--reply-timeout-ms", "20", "--angle-max-deg", "33",
         "--start-min-deg", "-22", "--continuous-torque-nm", "4", "--max-speed-deg-s", "500"]
    )  # fmt: skip
    lim = resolve_limits(cfg, prof, opts, 500.0)
    s = lim.safety
    assert (s.max_torque_nm, s.reply_timeout_s, s.angle_max_deg) == (5.0, 0.02, 33.0)
    assert s.continuous.rated_nm == 4.0 and s.max_speed_deg_s == 500.0
    assert lim.start_window_deg.lo == -22.0
    # the profile narrows silently: its window [-25, 35] inside the cap's [-30, 40]
    assert s.angle_min_deg == prof.angle_min_deg


def test_check_refuses_a_torque_flag_beyond_the_cap(capsys):
    assert main(["check", str(DISMM), "--max-torque", "30"]) == 2
    assert "beyond the cap" in one_line(capsys.readouterr().err)


class ScriptedBus:
    def __init__(self, frames):
        self.frames, self.sent = list(frames), []

    def send(self, msg, timeout=None):
        self.sent.append(bytes(msg.data))

    def recv(self, timeout=None):
        return self.frames.pop(0) if self.frames else None


def test_not_answering_says_what_arrived():
    cfg = load_motor_config()
    reply2 = ak70.pack_reply(2, 0.0, 0.0, 0.0, 30.0, 0, cfg.limits)
    frames = [
        can.Message(arbitration_id=0, data=reply2, is_extended_id=False),
        can.Message(arbitration_id=0x2901, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x020, is_error_frame=True, data=bytes(8)),
        can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)),
    ]
    motor = Ak70Motor(ScriptedBus(frames), 1, cfg)
    with pytest.raises(MotorNotResponding) as info:
        motor.enable(timeout_s=0.02)
    text = str(info.value)
    assert "other motor ids (2 x1)" in text
    assert "servo mode" in text and "0x2901" in text
    assert "no ACK" in text and "bus off" in text


def test_nothing_arrived_is_said_too():
    with pytest.raises(MotorNotResponding, match="nothing arrived"):
        Ak70Motor(ScriptedBus([]), 1, load_motor_config()).enable(timeout_s=0.01)


def test_frozen_replies_are_seen_by_the_driver():
    cfg = load_motor_config()
    data = ak70.pack_reply(1, 0.1, 0.0, 0.5, 30.0, 0, cfg.limits)
    msg = can.Message(arbitration_id=0, data=data, is_extended_id=False)
    t = iter([1.0, 1.05, 1.2]).__next__
    motor = Ak70Motor(ScriptedBus([msg, msg, msg]), 1, cfg, clock=t)
    motor.poll()
    assert motor.replies == 3
    assert motor.reply_unchanged_s(1.3) == pytest.approx(0.3)


def test_disable_on_a_blocking_dead_bus_ends_within_a_second():
    import time

    class DeadBus:
        def send(self, msg, timeout=None):
            time.sleep(timeout or 0.0)
            raise can.CanOperationError("bus off")

    motor = Ak70Motor(DeadBus(), 1, load_motor_config(), send_timeout_s=0.05)
    t0 = time.monotonic()
    problems = motor.disable()
    assert time.monotonic() - t0 < 1.0
    assert any("CUT MOTOR POWER" in p for p in problems)
