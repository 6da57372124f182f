"""Profile contract: schema, semantic checks and the numpy evaluator's formulas."""

from __future__ import annotations

import copy
import json
import math

import jsonschema
import numpy as np
import pytest
from bridge_helpers import DISMM, EXAMPLES, PKK, RMS, example_doc

from hardware_bridge.errors import BadInputError
from hardware_bridge.profile import (
    SCHEMA_ID,
    SCHEMA_PATH,
    curve,
    evaluate_profile,
    load_profile,
    load_schema,
    validate_profile,
)


def test_schema_file_is_a_valid_schema_with_the_contract_id():
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$id"] == SCHEMA_ID == "jaxswing.profile/1"
    assert load_schema() == schema


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_examples_validate(path):
    prof = load_profile(path, motor_max_torque_nm=25.0)
    jsonschema.validate(json.loads(path.read_text()), load_schema())
    assert prof.family in ("rms", "pkk", "dismm")


def test_rms_formula():
    prof = load_profile(RMS)
    p = prof.params
    # anchors (start, P1), (L, P2), (end, P3)
    got = evaluate_profile(prof, [-20.0, p["L"], 30.0])
    np.testing.assert_allclose(got, [p["P1"], p["P2"], p["P3"]], rtol=0, atol=1e-12)
    mid = 0.5 * (-20.0 + p["L"])
    assert evaluate_profile(prof, mid) == pytest.approx(0.5 * (p["P1"] + p["P2"]), abs=1e-12)


def test_pkk_formula():
    prof = load_profile(PKK)
    p = prof.params
    theta = np.linspace(-20, 30, 501)
    want = p["V1"] + (p["V2"] - p["V1"]) * 0.5 * (1 + np.tanh((theta - p["S"]) / p["W"]))
    np.testing.assert_allclose(evaluate_profile(prof, theta), want, rtol=0, atol=1e-12)
    assert evaluate_profile(prof, p["S"]) == pytest.approx(0.5 * (p["V1"] + p["V2"]), abs=1e-12)


def test_dismm_formula():
    prof = load_profile(DISMM)
    p = prof.params
    xs = [-20.0, p["C1"], p["C2"], 30.0]
    np.testing.assert_allclose(
        evaluate_profile(prof, xs), [p["D1"], p["D2"], p["D3"], p["D4"]], atol=1e-12
    )
    theta = 0.25 * p["C1"] + 0.75 * p["C2"]
    assert evaluate_profile(prof, theta) == pytest.approx(0.25 * p["D2"] + 0.75 * p["D3"])


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_angles_are_clipped_to_the_swing(path):
    prof = load_profile(path)
    assert evaluate_profile(prof, -90.0) == evaluate_profile(prof, -20.0)
    assert evaluate_profile(prof, 75.0) == evaluate_profile(prof, 30.0)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_vectorised_and_dict_input_agree_exactly(path):
    prof = load_profile(path)
    doc = json.loads(path.read_text())
    theta = np.linspace(-40, 50, 909).reshape(9, 101)
    out = evaluate_profile(prof, theta)
    assert out.shape == theta.shape
    np.testing.assert_array_equal(out, evaluate_profile(doc, theta))
    np.testing.assert_array_equal(out[3], [evaluate_profile(prof, t) for t in theta[3]])
    assert np.ndim(evaluate_profile(prof, 1.0)) == 0


def test_custom_swing_anchors():
    doc = example_doc(DISMM)
    doc["swing_deg"] = {"start": -15.0, "end": 25.0}
    prof = validate_profile(doc)
    assert evaluate_profile(prof, -15.0) == doc["params"]["D1"]
    assert evaluate_profile(prof, 25.0) == doc["params"]["D4"]
    assert evaluate_profile(prof, -20.0) == doc["params"]["D1"]  # clipped to the new start


def test_swing_defaults_to_minus20_plus30():
    doc = example_doc(RMS)
    assert "swing_deg" not in doc
    prof = validate_profile(doc)
    assert (prof.swing_start_deg, prof.swing_end_deg) == (-20.0, 30.0)


def test_curve_grid_is_exact_and_clamped():
    prof = load_profile(DISMM)
    angles, torques = curve(prof, clamp_nm=2.0)
    assert len(angles) == 101
    assert angles[0] == -20.0 and angles[-1] == 30.0
    assert all(a == -20.0 + 0.5 * i for i, a in enumerate(angles))
    assert torques.max() == 2.0


def _modified(path, edit):
    doc = copy.deepcopy(example_doc(path))
    edit(doc)
    return doc


BAD = [
    ("missing param", DISMM, lambda d: d["params"].pop("D2"), "params.D2"),
    ("unknown param", DISMM, lambda d: d["params"].update(X=1.0), "params.X"),
    ("param of other family", PKK, lambda d: d.update(family="rms"), "params.P1"),
    ("string torque", DISMM, lambda d: d["params"].update(D2="3"), "params.D2"),
    ("unknown family", DISMM, lambda d: d.update(family="spline"), "family"),
    ("wrong schema version", DISMM, lambda d: d.update(schema="jaxswing.profile/2"), "schema"),
    ("no schema", DISMM, lambda d: d.pop("schema"), "schema"),
    ("no provenance", DISMM, lambda d: d.pop("provenance"), "provenance"),
    ("provenance key", DISMM, lambda d: d["provenance"].pop("version"), "provenance.version"),
    ("unknown top-level", DISMM, lambda d: d.update(swing={"start": 0}), "swing"),
    ("radians", DISMM, lambda d: d.update(angle_unit="rad"), "angle_unit"),
    ("torque unit", DISMM, lambda d: d.update(torque_unit="Nm"), "torque_unit"),
    (
        "negative limit",
        DISMM,
        lambda d: d["limits"].update(max_torque_nm=-1.0),
        "limits.max_torque_nm",
    ),
    ("beyond profile limit", DISMM, lambda d: d["params"].update(D2=15.5), "params.D2"),
    (
        "beyond motor",
        DISMM,
        lambda d: (d["limits"].update(max_torque_nm=40.0), d["params"].update(D3=30.0)),
        "params.D3",
    ),
    ("negative in positive work", DISMM, lambda d: d["params"].update(D4=-0.5), "params.D4"),
    ("negative in positive work pkk", PKK, lambda d: d["params"].update(V2=-0.1), "params.V2"),
    ("locations out of order", DISMM, lambda d: d["params"].update(C1=14.0), "params.C2"),
    ("location below swing", DISMM, lambda d: d["params"].update(C1=-20.0), "params.C1"),
    ("location above swing", DISMM, lambda d: d["params"].update(C2=30.5), "params.C2"),
    ("rms L outside", RMS, lambda d: d["params"].update(L=35.0), "params.L"),
    ("pkk S outside", PKK, lambda d: d["params"].update(S=-25.0), "params.S"),
    ("pkk zero width", PKK, lambda d: d["params"].update(W=0.0), "params.W"),
    (
        "window inside swing",
        DISMM,
        lambda d: d["limits"].update(angle_max_deg=29.0),
        "limits.angle_max_deg",
    ),
    (
        "window min above swing",
        DISMM,
        lambda d: d["limits"].update(angle_min_deg=-10.0),
        "limits.angle_min_deg",
    ),
    (
        "swing reversed",
        DISMM,
        lambda d: d.update(swing_deg={"start": 30.0, "end": -20.0}),
        "swing_deg.end",
    ),
    ("nan torque", DISMM, lambda d: d["params"].update(D2=math.nan), "params.D2"),
    (
        "inf limit",
        DISMM,
        lambda d: d["limits"].update(angle_max_deg=math.inf),
        "limits.angle_max_deg",
    ),
    ("zero frequency", DISMM, lambda d: d.update(frequency_hz=0.0), "frequency_hz"),
    ("bool as number", DISMM, lambda d: d["params"].update(D1=True), "params.D1"),
]


@pytest.mark.parametrize("what, path, edit, field", BAD, ids=[b[0] for b in BAD])
def test_bad_profiles_name_the_field(what, path, edit, field):
    with pytest.raises(BadInputError) as info:
        validate_profile(_modified(path, edit), motor_max_torque_nm=25.0, source="p.json")
    assert info.value.field == field
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"p.json: {field}: ")


def test_not_an_object():
    with pytest.raises(BadInputError, match="JSON object"):
        validate_profile([1, 2, 3])
