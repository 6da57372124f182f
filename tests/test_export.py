"""Profile JSON export: schema validity, JAX vs the bridge's numpy evaluation, refusals."""

import datetime
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxswing
from hardware_bridge.errors import BadInputError
from hardware_bridge.profile import EXAMPLES_DIR, evaluate_profile, load_profile
from jaxswing.models._params import FREQUENCY_FACTORS, natural_frequency
from jaxswing.profiles._export import (
    PROFILE_NAMES,
    default_limits,
    export_profile,
    jax_evaluate,
    profile_document,
    profile_filename,
    write_profile,
)
from jaxswing.profiles._families import (
    FAMILIES,
    FamilyBounds,
    from_unconstrained,
    n_free,
    params_to_dict,
)
from jaxswing.profiles._fit import fit_family

DENSE_DEG = np.linspace(-25.0, 35.0, 5001)
NF_HZ = float(natural_frequency())


def random_params(family, positive_work, rng, bounds=FamilyBounds(max_torque_nm=15.0)):
    z = rng.normal(scale=2.0, size=n_free(family))
    return params_to_dict(family, from_unconstrained(family, z, positive_work, bounds))


def document(name, k, rng, **kwargs):
    family = name.split("-")[0].lower()
    positive_work = name.endswith("-PW")
    params = kwargs.pop("params", None) or random_params(family, positive_work, rng)
    provenance = {"model": "pendulum", "cost": "rms", "w": None, "pr_sim": -0.2}
    return profile_document(
        name, family, positive_work, k, k * NF_HZ, params, provenance=provenance, **kwargs
    )


def assert_same_torque(profile_or_doc):
    numpy_nm = evaluate_profile(profile_or_doc, DENSE_DEG)
    jax_nm = np.asarray(jax_evaluate(profile_or_doc, DENSE_DEG))
    np.testing.assert_allclose(jax_nm, numpy_nm, rtol=0, atol=1e-9)
    return np.max(np.abs(jax_nm - numpy_nm))


def test_every_exported_file_validates_and_evaluates_the_same(tmp_path):
    """The 24 files of a sweep (6 names × 4 frequencies), random valid params."""
    rng = np.random.default_rng(0)
    worst = 0.0
    for name in PROFILE_NAMES:
        for k in FREQUENCY_FACTORS:
            path = export_profile(tmp_path / "profiles", document(name, k, rng))
            assert path.name == f"{name}_{round(100 * k)}.json"
            profile = load_profile(path, motor_max_torque_nm=25.0)  # the bridge's own reader
            assert profile.name == name and profile.frequency_factor == k
            worst = max(worst, assert_same_torque(profile))
            worst = max(worst, assert_same_torque(json.loads(path.read_text())))
    assert len(list((tmp_path / "profiles").glob("*.json"))) == 24
    assert worst < 1e-12  # the same formulas: round-off only


@pytest.mark.parametrize("family", FAMILIES)
def test_jax_and_numpy_agree_on_random_params(family, tmp_path):
    """Many random valid profiles per family, both twins, odd PKK widths and another swing."""
    rng = np.random.default_rng(1)
    for i in range(40):
        positive_work = bool(i % 2)
        swing = (-20.0, 30.0) if i % 4 < 2 else (-15.0, 25.0)
        bounds = FamilyBounds(swing_deg=swing, max_torque_nm=20.0, min_gap_deg=0.1)
        params = random_params(family, positive_work, rng, bounds)
        if family == "pkk":
            params["W"] = float(rng.uniform(0.2, 6.0))
        name = family.upper() + ("-PW" if positive_work else "")
        doc = document(name, 1.0, rng, params=params, swing_deg=swing)
        profile = load_profile(write_profile(tmp_path / f"{i}.json", doc))
        assert_same_torque(profile)
        # exactly at the anchors too (the knots, the switch, the swing ends)
        anchors = np.array([*swing, *(v for n, v in params.items() if n in {"L", "S", "C1", "C2"})])
        np.testing.assert_allclose(
            np.asarray(jax_evaluate(profile, anchors)),
            evaluate_profile(profile, anchors),
            rtol=0,
            atol=1e-9,
        )


@pytest.mark.parametrize("path", sorted(EXAMPLES_DIR.glob("*.json")), ids=lambda p: p.name)
def test_bridge_examples_evaluate_the_same(path):
    assert_same_torque(load_profile(path))


def test_fitted_profile_round_trip(tmp_path):
    """Fit → document → file → bridge: the curve the bridge plays is the fitted curve."""
    angle = np.linspace(-20.0, 30.0, 420)
    torque = 6.0 * np.sin(np.radians(angle) * 3.0) + 2.0
    fit = fit_family("dismm", angle, torque, positive_work=False)
    doc = profile_document(
        None, "dismm", False, 0.8, 0.8 * NF_HZ, fit.params, provenance={"model": "m", "cost": "c"}
    )
    profile = load_profile(export_profile(tmp_path, doc))
    assert profile.name == "DISMM"
    np.testing.assert_allclose(
        evaluate_profile(profile, angle),
        np.asarray(jax.jit(lambda a: jax_evaluate(doc, a))(jnp.asarray(angle))),
        rtol=0,
        atol=1e-9,
    )
    residual = evaluate_profile(profile, angle) - torque
    assert np.sqrt(np.mean(residual**2)) == pytest.approx(fit.rmse_nm, rel=1e-6)


def test_document_fields():
    doc = profile_document(
        "PKK-PW",
        "pkk",
        True,
        1.1,
        1.1 * NF_HZ,
        {"V1": np.float64(4.0), "V2": jnp.asarray(0.5), "S": 8.0},
        provenance={"model": "muscle", "cost": "eq3", "w": 0.99, "pr_sim": -0.3, "seed": 3},
    )
    assert doc["schema"] == "jaxswing.profile/1"
    assert doc["angle_unit"] == "deg" and doc["torque_unit"] == "N*m"
    assert doc["swing_deg"] == {"start": -20.0, "end": 30.0}
    assert doc["params"] == {"V1": 4.0, "V2": 0.5, "S": 8.0, "W": 2.0}  # default width recorded
    prov = doc["provenance"]
    assert prov["version"] == jaxswing.__version__
    assert (prov["model"], prov["cost"], prov["w"], prov["pr_sim"], prov["seed"]) == (
        "muscle",
        "eq3",
        0.99,
        -0.3,
        3,
    )
    created = datetime.datetime.fromisoformat(prov["created"])
    assert created.utcoffset() == datetime.timedelta(0)
    json.dumps(doc, allow_nan=False)  # plain JSON types only
    assert profile_filename("DISMM-PW", 0.8) == "DISMM-PW_80.json"
    assert profile_filename("RMS", 1.1) == "RMS_110.json"
    assert profile_filename("PKK", 0.9) == "PKK_90.json"


def test_default_limits():
    assert default_limits("rms", {"P1": 1.0, "P2": -2.0, "P3": 0.0, "L": 0.0}) == {
        "max_torque_nm": 5.0,
        "angle_min_deg": -25.0,
        "angle_max_deg": 35.0,
    }
    lim = default_limits("dismm", {"D1": 0, "D2": -12.0, "D3": 3, "D4": 0, "C1": 0, "C2": 1})
    assert lim["max_torque_nm"] == pytest.approx(15.0)
    assert default_limits("pkk", {"V1": 24.0, "V2": 0, "S": 0, "W": 2})["max_torque_nm"] == 25.0


BAD = [
    ("params.L", "rms", False, {"P1": 1.0, "P2": 2.0, "P3": 1.0, "L": 31.0}),
    ("params.L", "rms", False, {"P1": 1.0, "P2": 2.0, "P3": 1.0, "L": -20.0}),
    ("params.C2", "dismm", False, {"D1": 1, "D2": 1, "D3": 1, "D4": 1, "C1": 10.0, "C2": 5.0}),
    ("params.P3", "rms", True, {"P1": 1.0, "P2": 2.0, "P3": -0.5, "L": 0.0}),
    ("params.V1", "pkk", False, {"V1": 30.0, "V2": 1.0, "S": 0.0, "W": 2.0}),
    ("params.W", "pkk", False, {"V1": 3.0, "V2": 1.0, "S": 0.0, "W": 0.0}),
]


@pytest.mark.parametrize(("field", "family", "positive_work", "params"), BAD)
def test_invalid_params_refuse_to_write(tmp_path, field, family, positive_work, params):
    # limits above the motor, so that the motor-range check is the one that refuses 30 N·m
    doc = profile_document(
        None,
        family,
        positive_work,
        0.9,
        0.9 * NF_HZ,
        params,
        limits={"max_torque_nm": 40.0},
        provenance={"model": "pendulum", "cost": "rms"},
    )
    path = tmp_path / "out" / "bad.json"
    with pytest.raises(BadInputError, match="refusing to write") as info:
        write_profile(path, doc)
    assert info.value.field == field
    assert str(path) in str(info.value)
    assert not path.exists()
    assert not list(tmp_path.rglob("*.json")) and not list(tmp_path.rglob("*.tmp"))


def test_other_refusals(tmp_path):
    doc = profile_document(
        None,
        "rms",
        False,
        0.9,
        1.48,
        {"P1": 1.0, "P2": 2.0, "P3": 1.0, "L": 0.0},
        provenance={"model": "pendulum", "cost": "rms"},
    )
    bad = {**doc, "params": {**doc["params"], "P2": float("nan")}}
    with pytest.raises(BadInputError, match="NaN"):
        write_profile(tmp_path / "nan.json", bad)
    with pytest.raises(BadInputError, match="limits.max_torque_nm"):
        write_profile(
            tmp_path / "lim.json", {**doc, "limits": {**doc["limits"], "max_torque_nm": 1.5}}
        )
    assert not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="does not match"):
        profile_document(
            "RMS-PW", "rms", False, 0.9, 1.48, doc["params"], provenance=doc["provenance"]
        )
    with pytest.raises(ValueError, match="unknown profile family"):
        profile_document(None, "spline", False, 0.9, 1.48, {}, provenance=doc["provenance"])
    with pytest.raises(ValueError, match="provenance"):
        profile_document(None, "rms", False, 0.9, 1.48, doc["params"], provenance={"model": "x"})
