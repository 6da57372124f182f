"""The subject and device file, the segment model, and the job's refusals of bad inputs."""

import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models import (
    DEFAULT_SUBJECT_FILE,
    LegParams,
    Subject,
    SubjectError,
    leg_vector_field,
    load_subject,
    muscle_leg,
    natural_frequency,
    physical_natural_frequency,
    subject_from_dict,
)
from jaxswing.models._params import WINTER_LEG_COM_FRACTION, WINTER_LEG_GYRATION_PROXIMAL
from jaxswing.models._pendulum import pendulum_vector_field

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "sweeps" / "freq_weight.py"


def test_default_file_is_todays_defaults_exactly():
    s = load_subject()
    assert s.source == str(DEFAULT_SUBJECT_FILE)
    assert s.leg_params() == LegParams()  # 80 kg, L = 0.365 m, point mass, bit for bit
    assert s.muscle_leg(0.9) == muscle_leg(0.9)
    assert s.device.max_torque_nm == 24.8  # the bridge's AK70-10 cap, read from its config


def test_point_mass_dynamics_unchanged_bit_for_bit():
    # The gyration ratio must enter as an exact identity at 1.0: today's numbers stay.
    leg = LegParams()
    x = jnp.array([0.3, 1.2])
    old = -(leg.g_m_s2 / leg.length_m) * jnp.sin(x[0]) + 2.0 / (leg.mass_kg * leg.length_m**2)
    assert float(pendulum_vector_field(0.0, x, 2.0, leg)[1]) == float(old)


def _small_angle_frequency_hz(leg):
    # Numerical frequency of the linearised free swing: eigenvalue of the Jacobian at rest.
    jac = jax.jacfwd(lambda x: pendulum_vector_field(0.0, x, 0.0, leg))(jnp.zeros(2))
    omega = np.max(np.abs(np.linalg.eigvals(np.asarray(jac)).imag))
    return omega / math.pi  # forward swings per second: half periods


@pytest.mark.parametrize("mass, com", [(80.0, 0.365), (55.0, 0.30), (110.0, 0.42)])
def test_winter_natural_frequency_matches_closed_form(mass, com):
    s = Subject(mass_kg=mass, com_length_m=com, segment_model="winter")
    leg = s.leg_params()
    # Physical pendulum: ω² = m·g·l_c / I, I = m·(0.560·ℓ)², l_c = 0.447·ℓ (Winter 2009).
    length = com / WINTER_LEG_COM_FRACTION
    closed = math.sqrt(9.8 * com / (WINTER_LEG_GYRATION_PROXIMAL * length) ** 2) / math.pi
    assert float(physical_natural_frequency(leg)) == pytest.approx(closed, rel=1e-12)
    assert _small_angle_frequency_hz(leg) == pytest.approx(closed, rel=1e-9)
    # About 36 % less inertia for the point mass, hence a lower natural frequency for Winter.
    point = Subject(mass_kg=mass, com_length_m=com).leg_params()
    assert float(point.inertia_kg_m2 / leg.inertia_kg_m2) == pytest.approx(0.637, abs=1e-3)
    assert _small_angle_frequency_hz(point) == pytest.approx(float(natural_frequency(point)))
    # The eq. 2 NF (the metronome reference) is the same for both segment models.
    assert float(natural_frequency(leg)) == float(natural_frequency(point))


def test_winter_leg_vector_field_uses_the_segment_inertia():
    s = Subject(segment_model="winter")
    model = s.muscle_leg(1.0)
    x = jnp.zeros(7).at[0].set(-0.3).at[4].set(0.08).at[5].set(0.1)
    d_tau = jax.grad(lambda t: leg_vector_field(0.0, x, t, model)[1])(0.0)
    assert float(d_tau) == pytest.approx(1.0 / float(s.leg_params().inertia_kg_m2), rel=1e-12)


def test_sizes_from_leg_length_and_height():
    s = subject_from_dict({"body": {"leg_length_m": 0.9}})
    assert s.com_length_m == pytest.approx(0.447 * 0.9)
    h = subject_from_dict({"body": {"height_m": 1.8, "muscle_strength_scale": 1.5}})
    assert h.com_length_m == pytest.approx(0.447 * 0.491 * 1.8)
    rf, bf = h.muscles()
    assert rf.f_max_n == pytest.approx(1.5 * 1200.0) and bf.f_max_n == pytest.approx(1.5 * 3000.0)


@pytest.mark.parametrize(
    "doc, words",
    [
        ({"body": {"mass_kg": 5.0}}, "mass_kg = 5 is outside"),
        ({"body": {"mass_kg": "heavy"}}, "must be a number"),
        ({"body": {"segment_model": "cylinder"}}, "segment_model must be one of"),
        ({"body": {"height_m": 1.8, "leg_length_m": 0.9}}, "give one of"),
        ({"body": {"massa": 80}}, "unknown key"),
        ({"legs": {}}, "unknown table"),
        ({"device": {"coulomb_nm": -1.0}}, "coulomb_nm = -1 is outside"),
        ({"device": {"motor_config": "no_such_motor.json"}}, "motor_config"),
    ],
)
def test_bad_documents_are_refused_in_one_line(doc, words):
    with pytest.raises(SubjectError) as info:
        subject_from_dict(doc, "x.toml")
    assert words in str(info.value) and "\n" not in str(info.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(SubjectError, match="cannot read"):
        load_subject(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[body\nmass_kg = 80")
    with pytest.raises(SubjectError, match="not valid TOML"):
        load_subject(bad)


def _run(*args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT, timeout=300
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "content, words",
    [
        ("[body]\nmass_kg = 5\n", "outside"),
        ("[body\n", "not valid TOML"),
        ("[body]\nsegment_model = 'cone'\n", "segment_model"),
    ],
)
def test_sweep_refuses_bad_subject_files(tmp_path, content, words):
    path = tmp_path / "s.toml"
    path.write_text(content)
    proc = _run("--subject", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --subject:") and words in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("freqs", ["50", "0.8,1.5", "0.3"])
def test_sweep_refuses_out_of_range_frequencies(tmp_path, freqs):
    proc = _run("--freqs", freqs, "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "outside the supported range" in lines[0]
    assert not (tmp_path / "o" / "summary.json").exists()


def test_undeliverable_profile_is_reported_not_exported(tmp_path):
    from jaxswing.pipeline._profiles_stage import export_if_deliverable
    from jaxswing.profiles import default_limits, profile_document

    params = {"P1": 0.0, "P2": 30.0, "P3": 0.0, "L": 5.0}  # 30 N·m: beyond the AK70-10's cap
    doc = profile_document(
        "RMS", "rms", False, 1.2, 1.98, params, limits=default_limits("rms", params, 24.8),
        provenance={"model": "muscle", "cost": "eq3"},
    )  # fmt: skip
    path, why = export_if_deliverable(tmp_path, doc, 24.8)
    assert path is None and "cannot deliver" in why
    assert list(tmp_path.iterdir()) == []
    ok = dict(doc, params=dict(params, P2=3.0), limits=default_limits("rms", {**params, "P2": 3.0}))
    path, why = export_if_deliverable(tmp_path, ok, 24.8)
    assert why is None and path.exists()


def test_calibration_meets_the_timing_over_the_accepted_range():
    sys.path.insert(0, str(SCRIPT.parent))
    from freq_weight import FREQUENCY_FACTOR_RANGE

    from jaxswing.problems import calibrate

    _, report = calibrate(list(FREQUENCY_FACTOR_RANGE))
    assert np.all(np.asarray(report.meets_timing))
