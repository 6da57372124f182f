"""The trial as the rig runs it: the bridge's control law in JAX, the device, the human."""

import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hardware_bridge.fsm import SwingPhase, SwingState, step_swing
from hardware_bridge.profile import evaluate_profile, load_profile
from hardware_bridge.safety import clamp_torque, rate_limit
from hardware_bridge.velocity import VelocityState, step_velocity
from jaxswing.profiles import RigLaw, RigState, profile_table, rig_step

EXAMPLES = Path(__file__).resolve().parents[1] / "hardware_bridge" / "examples"


def _angle_trace(seed, freq_hz, seconds=3.0, rate_hz=500.0):
    # A swinging hip as the encoder reports it: 14-bit quantised, noisy, with a few spikes
    # large enough to cross the deadband (the dwell's reason to exist).
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate_hz)) / rate_hz
    theta = 5.0 + 25.0 * np.sin(2 * np.pi * freq_hz * t) + 0.05 * rng.standard_normal(t.size)
    spikes = rng.choice(t.size, 6, replace=False)
    theta[spikes] += rng.choice([-1.0, 1.0], 6) * 0.6
    return t, np.round(theta / (360 / 2**14)) * (360 / 2**14)


def _bridge(profile, t, theta, law):
    velocity, swing, torque = VelocityState(), SwingState(), 0.0
    from hardware_bridge.fsm import SwingParams

    params = SwingParams(law.deadband_deg_s, law.min_dwell_s)
    out, phases = [], []
    for ti, th in zip(t, theta):
        velocity = step_velocity(velocity, th, ti, law.cutoff_hz)
        swing = step_swing(swing, velocity.velocity_deg_s, ti, params)
        forward = swing.phase is SwingPhase.FORWARD
        request = float(evaluate_profile(profile, th)) if forward else 0.0
        torque = rate_limit(
            torque, clamp_torque(request, law.max_torque_nm), law.max_torque_rate_nm_s / 500.0
        )
        out.append(torque)
        phases.append(forward)
    return np.array(out), np.array(phases)


def _jax(profile, t, theta, law):
    table = jnp.asarray(profile_table(profile))

    def step(state, x):
        state, torque = rig_step(state, x[1], x[0], table, law)
        return state, (torque, state.forward)

    _, (torque, forward) = jax.lax.scan(step, RigState(), jnp.stack([t, theta], axis=1))
    return np.asarray(torque), np.asarray(forward) > 0


@pytest.mark.parametrize(
    "name, freq_hz, max_torque, rate",
    [
        ("DISMM-PW_80.json", 1.32, 24.8, 250.0),
        ("PKK-PW_110.json", 1.81, 24.8, 250.0),
        ("RMS_90.json", 1.48, 24.8, 250.0),
        ("RMS_90.json", 1.48, 1.0, 20.0),  # the clamp and the rate limit both binding
        ("DISMM-PW_80.json", 0.9, 2.0, 40.0),
    ],
)
def test_transcribed_law_equals_the_bridge(name, freq_hz, max_torque, rate):
    profile = load_profile(EXAMPLES / name)
    t, theta = _angle_trace(zlib.crc32(name.encode()) % 1000, freq_hz)
    law = RigLaw(max_torque_nm=max_torque, max_torque_rate_nm_s=rate)
    ref, ref_forward = _bridge(profile, t, theta, law)
    ours, forward = _jax(profile, t, theta, law)
    np.testing.assert_array_equal(forward, ref_forward)
    assert ref_forward.any() and not ref_forward.all()
    np.testing.assert_allclose(ours, ref, atol=1e-3)
    if max_torque < 5:
        assert np.max(np.abs(ref)) == pytest.approx(max_torque)  # the clamp did bind


def test_profile_table_reproduces_the_bridge():
    for path in EXAMPLES.glob("*.json"):
        profile = load_profile(path)
        angle = np.random.default_rng(0).uniform(-30, 40, 5000)
        from jaxswing.profiles import table_torque

        ours = np.asarray(table_torque(jnp.asarray(profile_table(profile)), angle))
        np.testing.assert_allclose(ours, evaluate_profile(profile, angle), atol=1e-3)


# --- the trial ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibrated():
    from jaxswing.problems import calibrate

    models, _ = calibrate([0.8, 1.2])
    return [jax.tree_util.tree_map(lambda x, i=i: x[i], models) for i in range(2)]


def _trial(model, device, cont=1.0, table=None):
    from jaxswing.profiles import simulate_trial, ticks_for

    law = RigLaw(max_torque_nm=24.8, max_torque_rate_nm_s=250.0)
    table = jnp.zeros(18001) if table is None else table
    n = ticks_for([model.controller.swing_time_s])
    return jax.jit(simulate_trial, static_argnums=5)(model, device, table, law, cont, n)


def test_za_equals_ne_without_device_friction_and_inertia(calibrated):
    from jaxswing.profiles import TrialDevice

    m = calibrated[0]
    ne = _trial(m, TrialDevice())
    za = _trial(m, TrialDevice(worn=1.0))
    for k in ("emg_metric", "rms_bio_torque_nm", "tracking_rms_deg"):
        assert float(za[k]) == float(ne[k])
    # ... and a device with inertia and friction is felt (so the equality above can fail).
    heavy = _trial(
        m, TrialDevice(worn=1.0, inertia_kg_m2=0.05, viscous_nms_rad=0.5, coulomb_nm=0.3)
    )
    assert abs(float(heavy["emg_metric"]) / float(ne["emg_metric"]) - 1) > 0.01


def test_single_swing_trial_is_the_calibrated_swing(calibrated):
    # continuous off, no device: the swing of eq. 4 (RMS τ_b as the calibration reports it).
    from jaxswing.models import swing_report
    from jaxswing.profiles import TrialDevice

    m = calibrated[0]
    one = _trial(m, TrialDevice(), cont=0.0)
    rep = swing_report(m)
    assert float(one["rms_bio_torque_nm"]) == pytest.approx(float(rep.rms_bio_torque_nm), rel=5e-3)
    assert float(one["theta_max_deg"]) == pytest.approx(float(rep.peak_angle_deg), abs=0.05)


def test_assistance_is_played_only_forward(calibrated):
    from jaxswing.profiles import TrialDevice

    m = calibrated[1]
    table = jnp.asarray(profile_table(load_profile(EXAMPLES / "RMS_90.json")))
    ap = _trial(m, TrialDevice(worn=1.0, assistance=1.0), table=table)
    za = _trial(m, TrialDevice(worn=1.0), table=table)
    assert float(ap["rms_motor_torque_nm"]) > 0.2 and float(za["rms_motor_torque_nm"]) == 0.0


def test_consistent_weighting_holds_the_effort_ratio():
    from jaxswing.problems import DEFAULT_W, consistent_weight, effort_ratio

    ks = (0.8, 0.9, 1.0, 1.1, 1.2)
    literal = [float(effort_ratio(DEFAULT_W, k)) for k in ks]
    consistent = [float(effort_ratio(consistent_weight(k), k)) for k in ks]
    # As printed, the weight grows with k² (3.5 -> 7.9 at w = 0.995); consistent holds it.
    assert literal[0] == pytest.approx(3.5, abs=0.01) and literal[-1] == pytest.approx(
        7.87, abs=0.01
    )
    np.testing.assert_allclose(np.array(literal) / np.square(ks), literal[2], rtol=1e-12)
    np.testing.assert_allclose(consistent, literal[2], rtol=1e-12)
    assert float(consistent_weight(1.0)) == pytest.approx(DEFAULT_W, abs=1e-15)


def _parse_fidelity(text):
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and cells[0] not in ("variant", "---"):
            try:
                rows[cells[0]] = [float(c) for c in cells[1:]]
            except ValueError:
                pass
    return rows


def test_fidelity_correlations_are_recomputed_from_trials(tmp_path):
    import scipy.stats

    from hardware_analysis import paper
    from jaxswing.models import Subject
    from jaxswing.pipeline import _trials_stage as stage

    rng = np.random.default_rng(4)
    trials = []
    for v in stage.variants():
        for name in paper.PROFILES:
            for k in paper.FREQUENCY_FACTORS:
                trials.append({
                    "name": name, "freq_factor": k, "variant": v, "headline": v == stage.HEADLINE,
                    "predicted_vs_no_exo": float(rng.normal(-0.2, 0.1)),
                    "predicted_vs_unpowered": float(rng.normal(-0.1, 0.1)),
                    "beat_error_deg": {"AP": 0.1},
                })  # fmt: skip
    fidelity = stage.fidelity_from_trials(trials)
    law = RigLaw(max_torque_nm=24.8, max_torque_rate_nm_s=250.0)
    (tmp_path / "figures").mkdir()
    stage.write_fidelity(fidelity, trials, Subject(), law, tmp_path)
    rows = _parse_fidelity((tmp_path / "fidelity.md").read_text())
    assert len(rows) == len(stage.variants()) + 1
    for v in stage.variants():
        cells = [c for c in trials if c["variant"] == v]
        x2 = [c["predicted_vs_no_exo"] for c in cells]
        y2 = [paper.TABLE2[c["name"]][c["freq_factor"]] for c in cells]
        x3 = [c["predicted_vs_unpowered"] for c in cells]
        y3 = [paper.TABLE3[c["name"]][c["freq_factor"]] for c in cells]
        expect = [
            scipy.stats.spearmanr(x2, y2).statistic,
            scipy.stats.pearsonr(x2, y2).statistic,
            100 * np.mean(np.abs(np.subtract(x2, y2))),
            scipy.stats.spearmanr(x3, y3).statistic,
            scipy.stats.pearsonr(x3, y3).statistic,
            100 * np.mean(np.abs(np.subtract(x3, y3))),
        ]
        got = rows[stage._label(v)]
        np.testing.assert_allclose(got, expect, atol=0.051)  # the table prints 2 and 1 decimals
    # The paper's own simulation: Table 1 against Table 2, Spearman -0.57 (the number).
    assert rows[stage.PAPER_SIMULATION][0] == pytest.approx(-0.57, abs=0.005)
