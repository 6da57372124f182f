"""AS5048A frame parsing (no hardware needed), the CSV log, and motor config validation."""

from __future__ import annotations

import copy
import json
import sys

import pytest

from hardware_bridge.encoder import EncoderError, parse_as5048a_word
from hardware_bridge.errors import BadInputError
from hardware_bridge.log import HEADER, CycleLog
from hardware_bridge.motor_config import (
    DEFAULT_MOTOR_CONFIG_PATH,
    load_motor_config,
    motor_config_from_dict,
)


def with_parity(word: int) -> int:
    return word | (0x8000 if word.bit_count() % 2 else 0)


def test_as5048a_parse():
    assert parse_as5048a_word(with_parity(0)) == 0.0
    assert parse_as5048a_word(with_parity(0x2000)) == pytest.approx(180.0)
    assert parse_as5048a_word(with_parity(0x3FFF)) == pytest.approx(360.0 * 16383 / 16384)
    with pytest.raises(EncoderError, match="parity"):
        parse_as5048a_word(with_parity(0x1234) ^ 0x8000)
    with pytest.raises(EncoderError, match="error flag"):
        parse_as5048a_word(with_parity(0x4000 | 0x0123))


def test_spidev_is_not_imported_by_default():
    import hardware_bridge.encoder  # noqa: F401

    assert "spidev" not in sys.modules


def test_log_header_and_rows_reach_the_file_immediately(tmp_path):
    path = tmp_path / "log.csv"
    log = CycleLog(path)
    log.write(0.0, -20.0, 1.5, "BACKWARD", 0.0, None, "")
    log.write(0.002, -19.9, 2.5, "FORWARD", 0.5, 0.49, "estop: emergency, stop\nnow")
    # read while still open: line buffering means nothing waits in a Python buffer
    lines = path.read_text().splitlines()
    # the original seven columns stay first and unchanged (jaxswing reads them); new ones appended
    assert lines[0] == HEADER
    assert HEADER.startswith(
        "t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault,"
    )
    assert HEADER.split(",")[7:] == [
        "temperature_c",
        "error_code",
        "reply_age_ms",
        "lateness_ms",
        "beat",
    ]
    assert lines[1] == "0.000000,-20.000000,1.5000,BACKWARD,0.000000,,,,,,,0"
    assert lines[2].split(",")[6] == "estop: emergency; stop now"
    assert len(lines) == 3
    log.close()


def test_shipped_motor_config_loads():
    cfg = load_motor_config()
    assert cfg.name == "AK70-10" and cfg.temperature_limit_c == 80.0
    assert cfg.errors[0] == "no error"


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d.update(protocol="servo-v3"), "protocol"),
        (lambda d: d["ranges"].update(torque_nm=[25, -25]), "ranges.torque_nm"),
        (lambda d: d["ranges"].pop("kd"), "ranges.kd"),
        (lambda d: d["joint"].update(direction=2), "joint.direction"),
        (lambda d: d["can"].update(extended_id=True), "can.extended_id"),
        (lambda d: d.update(temperature_limit_c="hot"), "temperature_limit_c"),
    ],
)
def test_bad_motor_config_names_the_field(edit, field):
    doc = copy.deepcopy(json.loads(DEFAULT_MOTOR_CONFIG_PATH.read_text()))
    edit(doc)
    with pytest.raises(BadInputError) as info:
        motor_config_from_dict(doc, source="m.json")
    assert info.value.field == field
