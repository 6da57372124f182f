"""AK70-10 MIT-mode codec: pinned byte vectors, round trips within one LSB, replies."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hardware_bridge import ak70
from hardware_bridge.motor_config import default_motor_config

LIM = default_motor_config().limits


def test_shipped_config_has_the_design_ranges():
    cfg = default_motor_config()
    assert cfg.protocol == "mit-v1"
    assert (LIM.position_rad.lo, LIM.position_rad.hi) == (-12.5, 12.5)
    assert (LIM.velocity_rad_s.lo, LIM.velocity_rad_s.hi) == (-50.0, 50.0)
    assert (LIM.torque_nm.lo, LIM.torque_nm.hi) == (-25.0, 25.0)
    assert (LIM.kp.lo, LIM.kp.hi) == (0.0, 500.0)
    assert (LIM.kd.lo, LIM.kd.hi) == (0.0, 5.0)
    assert cfg.max_torque_nm == 25.0


@pytest.mark.parametrize(
    "args, expected",
    [
        # pure torque control, zero torque: p, v at mid-range (truncated), gains 0, torque 0x7FF
        ((0.0, 0.0, 0.0, 0.0, 0.0), "7F FF 7F F0 00 00 07 FF"),
        # every field at its minimum / maximum
        ((-12.5, -50.0, 0.0, 0.0, -25.0), "00 00 00 00 00 00 00 00"),
        ((12.5, 50.0, 500.0, 5.0, 25.0), "FF FF FF FF FF FF FF FF"),
        # out of range values clamp
        ((99.0, -99.0, -1.0, 9.0, 1e6), "FF FF 00 00 00 FF FF FF"),
        # +10 N*m: (10+25)*4095/50 = 2866.5 -> 2866 = 0xB32
        ((0.0, 0.0, 0.0, 0.0, 10.0), "7F FF 7F F0 00 00 0B 32"),
        # Kp = 100 -> 100*4095/500 = 819 = 0x333, Kd = 1 -> 819 = 0x333
        ((0.0, 0.0, 100.0, 1.0, 0.0), "7F FF 7F F3 33 33 37 FF"),
    ],
)
def test_command_vectors(args, expected):
    assert ak70.pack_command(*args, limits=LIM).hex(" ").upper() == expected


def test_special_frames():
    assert ak70.ENTER_MOTOR_MODE.hex(" ").upper() == "FF FF FF FF FF FF FF FC"
    assert ak70.EXIT_MOTOR_MODE.hex(" ").upper() == "FF FF FF FF FF FF FF FD"
    assert ak70.SET_ZERO.hex(" ").upper() == "FF FF FF FF FF FF FF FE"
    assert ak70.special_frame_kind(ak70.EXIT_MOTOR_MODE) == "exit"
    assert ak70.special_frame_kind(ak70.pack_torque(0.0)) is None
    with pytest.raises(ak70.FrameError):
        ak70.unpack_command(ak70.ENTER_MOTOR_MODE)


def test_default_limits_are_the_shipped_file():
    assert ak70.pack_torque(3.0) == ak70.pack_torque(3.0, LIM)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_is_refused(bad):
    with pytest.raises(ValueError):
        ak70.pack_command(0.0, 0.0, 0.0, 0.0, bad)


@given(
    p=st.floats(-12.5, 12.5),
    v=st.floats(-50, 50),
    kp=st.floats(0, 500),
    kd=st.floats(0, 5),
    t=st.floats(-25, 25),
)
def test_command_round_trip_within_one_lsb(p, v, kp, kd, t):
    cmd = ak70.unpack_command(ak70.pack_command(p, v, kp, kd, t, LIM), LIM)
    for got, want, rng, bits in [
        (cmd.position_rad, p, LIM.position_rad, 16),
        (cmd.velocity_rad_s, v, LIM.velocity_rad_s, 12),
        (cmd.kp, kp, LIM.kp, 12),
        (cmd.kd, kd, LIM.kd, 12),
        (cmd.torque_nm, t, LIM.torque_nm, 12),
    ]:
        one_lsb = ak70.lsb(rng, bits)
        # truncation: decoded value is at most one LSB below, never above (+fp slack)
        assert want - one_lsb - 1e-12 <= got <= want + 1e-9 * one_lsb + 1e-12


@given(
    mid=st.integers(0, 255),
    p=st.floats(-12.5, 12.5),
    v=st.floats(-50, 50),
    t=st.floats(-25, 25),
    temp=st.integers(-40, 215),
    err=st.integers(0, 255),
)
def test_reply_round_trip_within_one_lsb(mid, p, v, t, temp, err):
    reply = ak70.unpack_reply(ak70.pack_reply(mid, p, v, t, temp, err, LIM), LIM)
    assert reply.motor_id == mid
    assert reply.error_code == err
    assert reply.temperature_c == temp
    assert abs(reply.position_rad - p) <= ak70.lsb(LIM.position_rad, 16)
    assert abs(reply.velocity_rad_s - v) <= ak70.lsb(LIM.velocity_rad_s, 12)
    assert abs(reply.torque_nm - t) <= ak70.lsb(LIM.torque_nm, 12)


def test_every_integer_code_survives_decode_encode():
    """decode → encode is the identity on every code (the 1e-9 LSB rounding tolerance)."""
    for bits, rng in [(12, LIM.torque_nm), (12, LIM.kp), (16, LIM.position_rad)]:
        codes = range(1 << bits)
        assert all(
            ak70.float_to_uint(ak70.uint_to_float(u, rng, bits), rng, bits) == u for u in codes
        )


def test_reply_vector_with_error_code_and_odd_id():
    # motor id 0x7F, p = 0x8000, v = 0x800, t = 0x800, 75 C raw byte (35 C), error 5
    data = bytes.fromhex("7F 80 00 80 08 00 4B 05")
    r = ak70.unpack_reply(data, LIM)
    assert r.motor_id == 0x7F
    assert r.error_code == 5
    assert r.temperature_c == 75 - 40
    assert r.position_rad == pytest.approx(-12.5 + 0x8000 * 25 / 65535)
    assert r.velocity_rad_s == pytest.approx(-50 + 0x800 * 100 / 4095)
    assert r.torque_nm == pytest.approx(-25 + 0x800 * 50 / 4095)
    assert default_motor_config().describe_error(5) == "encoder fault"
    assert default_motor_config().describe_error(99) == "unknown error code 99"


@pytest.mark.parametrize("n", [0, 6, 7, 9])
def test_reply_of_wrong_length_is_refused(n):
    with pytest.raises(ak70.FrameError):
        ak70.unpack_reply(bytes(n), LIM)


def test_lsb_sizes():
    assert ak70.lsb(LIM.torque_nm, 12) == pytest.approx(50 / 4095)
    assert np.isclose(ak70.uint_to_float(0x7FF, LIM.torque_nm, 12), -0.0061, atol=1e-4)


def test_bit_layout_fields_are_independent():
    """Changing one field changes only its own bits (layout per hardware_bridge/README.md)."""
    base = ak70.pack_command(0.0, 0.0, 0.0, 0.0, 0.0, LIM)
    masks = {
        0: [0, 1],
        1: [2, 3],
        2: [3, 4],
        3: [5, 6],
        4: [6, 7],
    }
    values = [
        (5.0, 0, 0, 0, 0),
        (0, 20.0, 0, 0, 0),
        (0, 0, 250.0, 0, 0),
        (0, 0, 0, 2.5, 0),
        (0, 0, 0, 0, 12.0),
    ]
    for field, args in enumerate(values):
        changed = [
            i
            for i, (a, b) in enumerate(zip(base, ak70.pack_command(*args, limits=LIM), strict=True))
            if a != b
        ]
        assert changed and set(changed) <= set(masks[field]), (field, changed)
