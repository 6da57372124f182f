"""Human-in-the-loop optimisation (jaxswing.hilo, sweeps/hilo.py, sweeps/hilo_benchmark.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from jaxswing import hilo

REPO = Path(__file__).resolve().parents[1]


def _quadratic(u, centre):
    return 0.5 * np.sum(((u - centre) / 0.4) ** 2, axis=-1) - 0.3


def test_gp_posterior_recovers_planted_quadratic_optimum():
    rng = np.random.default_rng(1)
    centre = np.array([0.3, 0.7])
    X = rng.uniform(size=(30, 2))
    y = _quadratic(X, centre) + 0.01 * rng.standard_normal(30)
    fit = hilo.fit_gp(X, y, use_prior=False)
    grid = hilo.design(2, 1024, seed=3)
    mean, _ = hilo.posterior(fit, X, y, None, grid, None)
    best = grid[np.argmin(mean)]
    assert np.linalg.norm(best - centre) < 0.08
    assert abs(mean.min() - (-0.3)) < 0.03
    assert fit.noise < 0.05
    # Noisy EI is largest near the optimum, not at the far corner.
    ei = hilo.noisy_expected_improvement(fit, X, y, None, grid, None)
    assert np.all(ei >= 0)
    assert np.linalg.norm(grid[np.argmax(ei)] - centre) < 0.25


def test_rho_zero_ignores_the_prior():
    rng = np.random.default_rng(2)
    X = rng.uniform(size=(12, 3))
    y = _quadratic(X, np.full(3, 0.5)) + 0.02 * rng.standard_normal(12)
    grid = hilo.design(3, 256, seed=0)
    s_a, s_b = rng.standard_normal(12), 10 * rng.standard_normal(12)
    sc_a, sc_b = rng.standard_normal(256), rng.standard_normal(256)
    fit_a = hilo.fit_gp(X, y, s_a, use_prior=False)
    fit_b = hilo.fit_gp(X, y, s_b, use_prior=False)
    assert fit_a.rho == 0.0 and fit_a == fit_b
    ma, sa = hilo.posterior(fit_a, X, y, s_a, grid, sc_a)
    mb, sb = hilo.posterior(fit_b, X, y, s_b, grid, sc_b)
    np.testing.assert_allclose(ma, mb, atol=1e-12)
    np.testing.assert_allclose(sa, sb, atol=1e-12)
    # The same fit with the prior switched on does move the mean: the test can fail.
    fit_c = hilo.fit_gp(X, y, s_b, use_prior=True)
    fit_c = type(fit_c)(**{**fit_c.__dict__, "rho": 1.0})
    mc, _ = hilo.posterior(fit_c, X, y, s_b, grid, sc_b)
    assert np.max(np.abs(mc - ma)) > 0.1


def test_rho_is_learned_with_its_sign_and_an_unrelated_prior_gets_none():
    rng = np.random.default_rng(4)
    X = rng.uniform(size=(20, 2))
    truth = _quadratic(X, np.array([0.6, 0.4]))
    y = truth + 0.02 * rng.standard_normal(20)
    helpful = hilo.fit_gp(X, y, truth, use_prior=True)
    misleading = hilo.fit_gp(X, y, -truth, use_prior=True)
    unrelated = hilo.fit_gp(X, y, truth.std() * rng.standard_normal(20), use_prior=True)
    assert helpful.rho > 0.7
    assert misleading.rho < -0.7
    assert abs(unrelated.rho) < 0.2


def test_bo_prior_opens_at_the_simulation_optimum_then_as_bo_does():
    from jaxswing.hilo._strategies import N_INIT_BO

    u = hilo.design(3, 64, seed=0)
    prior = np.random.default_rng(6).standard_normal(64)
    bo = hilo.Optimiser("bo", u, seed=3)
    bo_opening = []
    for _ in range(N_INIT_BO):
        bo_opening.append(bo.ask())
        bo.tell(bo_opening[-1], 0.0)
    # The simulation's optimum is also bo's second trial: it must not be played twice.
    prior[bo_opening[1]] = -10.0
    opt = hilo.Optimiser("bo-prior", u, prior, seed=3)
    asked = []
    for _ in range(N_INIT_BO + 2):
        asked.append(opt.ask())
        opt.tell(asked[-1], float(prior[asked[-1]]))
    assert asked[0] == bo_opening[1]
    rest = [int(i) for i in bo.order if i != bo_opening[1]][:N_INIT_BO]
    assert asked[1 : 1 + N_INIT_BO] == rest
    assert rest[:2] == [bo_opening[0], bo_opening[2]]


def test_closed_form_likelihood_gradient_equals_autodiff_of_tinygp():
    import jax

    from jaxswing.hilo import _gp

    rng = np.random.default_rng(5)
    for rows, d, n in [(16, 3, 11), (8, 6, 8)]:
        X = rng.uniform(size=(rows, d))
        y, s = 0.05 * rng.standard_normal((2, rows))
        mask = np.arange(rows) < n
        theta = 0.4 * rng.standard_normal(d + 4)
        value, grad = _gp._nll_value_and_grad(theta, X, y, s, mask)
        ref_value, ref_grad = jax.value_and_grad(_gp._neg_log_likelihood)(theta, X, y, s, mask)
        assert abs(value - ref_value) < 1e-10
        assert abs(_gp._nll_value(theta, X, y, s, mask) - ref_value) < 1e-10
        np.testing.assert_allclose(grad, ref_grad, rtol=1e-7, atol=1e-9)


def _noisy_sphere(noise, seed):
    rng = np.random.default_rng(seed)
    return lambda x: float(np.sum((np.asarray(x) - 0.3) ** 2) + noise * rng.standard_normal())


@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_cma_noise_handling_one_trial_at_a_time_equals_cmas_own_loop(noise):
    from jaxswing.hilo._cma import NoisyCMA

    x0, generations = np.full(3, 0.6), 10
    # cma's documented loop: the handler re-evaluates through the function itself.
    ref, f_ref = NoisyCMA(x0, seed=5), _noisy_sphere(noise, 0)
    for _ in range(generations):
        X = ref.es.ask()
        fit = [float(np.median([f_ref(x) for _ in range(int(ref.noise.evaluations))])) for x in X]
        ref.es.tell(X, fit)
        ref.es.sigma *= ref.noise(X, fit, f_ref, ref.es.ask)
    # One trial per ask/tell, as on the rig, told the same stream of costs.
    opt, f = NoisyCMA(x0, seed=5), _noisy_sphere(noise, 0)
    while opt.es.countiter < generations or opt._queue:
        opt.tell(f(opt.ask()))
    np.testing.assert_allclose(opt.es.mean, ref.es.mean, rtol=1e-12)
    assert opt.es.sigma == pytest.approx(ref.es.sigma, rel=1e-12)
    assert opt.noise.evaluations == ref.noise.evaluations
    # The handler acts: pure noise raises the evaluations per fitness, none leaves them at 1.
    assert (ref.noise.evaluations > 1.5) == (noise > 0)


def test_cma_replays_a_generation_s_samples_after_telling_it():
    from jaxswing.hilo._cma import CMA_REEVALUATIONS, NoisyCMA

    opt = NoisyCMA(np.full(4, 0.5), seed=1)
    f = _noisy_sphere(0.05, 1)
    generation = []
    for _ in range(opt.es.popsize):
        generation.append(opt.ask())
        opt.tell(f(generation[-1]))
    assert opt.es.countiter == 1
    again = [opt.ask()]
    opt.tell(f(again[0]))
    again += [opt.ask() for _ in range(CMA_REEVALUATIONS - 1)]
    assert all(any(np.array_equal(x, g) for g in generation) for x in again)


_MANY_RUNS_EI = """
import json
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jaxswing.hilo import _gp
runs, n, d, m = 512, 20, 4, 256
rng = np.random.default_rng(7)
X = rng.uniform(0, 1, (runs, n, d))
y = rng.normal(size=(runs, n))
s = y + 0.3 * rng.normal(size=(runs, n))
Xc, sc = rng.uniform(0, 1, (m, d)), rng.normal(size=m)
fits = [_gp.GPFit(1.0, (0.3,) * d, 0.1, 0.0, 0.5, 0.0) for _ in range(runs)]
ei = _gp.noisy_expected_improvements(fits, X, y, s, Xc, sc, list(range(runs)))
mean, sd = _gp.posteriors(fits, X, y, s, Xc, sc)
alone = [
    (_gp.noisy_expected_improvement(fits[i], X[i], y[i], s[i], Xc, sc, seed=i),
     *_gp.posterior(fits[i], X[i], y[i], s[i], Xc, sc))
    for i in (0, 255, 511)
]
err = max(
    float(np.max(np.abs(a - b)))
    for i, (e, mu, sig) in zip((0, 255, 511), alone)
    for a, b in ((ei[i], e), (mean[i], mu), (sd[i], sig))
)
print(json.dumps({"shape": list(ei.shape), "err": err}))
"""


def test_many_runs_of_noisy_ei_finish_on_every_core():
    """512 runs in one call, on all the CPU's cores (pinned to one core, the hang this guards
    against cannot happen): the batched EI and posterior must finish, and equal each run alone.
    A batched LAPACK call inside the program used to hang XLA's CPU thread pool here (the
    subprocess and its timeout turn that into a failure)."""
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", _MANY_RUNS_EI], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["shape"] == [512, 256]
    assert out["err"] < 1e-12


def test_many_runs_at_once_equal_each_run_alone():
    rng = np.random.default_rng(6)
    family, n = "dismm", 128
    u, prior = _synthetic_prior(family, n)
    opts = [hilo.Optimiser(s, u, prior, seed=k) for k, s in enumerate(["bo-prior", "bo"] * 3)]
    opts.append(hilo.Optimiser("cma", u, prior, seed=9))
    # Two lengths of run: each (strategy, length) group of two or one is fitted as one batch.
    for k, opt in enumerate(opts):
        for i in rng.choice(n, size=4 + (k % 4) // 2, replace=False):
            opt.tell(int(i), prior[i] + 0.05 * rng.standard_normal())
    together = hilo.ask_all(opts)
    recommended = hilo.recommend_all(opts)
    alone = []
    for opt in opts:
        copy = hilo.Optimiser(opt.strategy, u, prior, seed=opt.seed)
        for i, c in zip(opt.indices, opt.costs):
            copy.tell(i, c)
        alone.append(
            (copy.ask(), copy.recommend(), copy.model() if opt.strategy != "cma" else None)
        )
    assert together == [a for a, _, _ in alone]
    assert recommended == [r for _, r, _ in alone]
    for opt, (_, _, fit) in zip(opts, alone):
        if fit is not None:
            np.testing.assert_allclose(
                opt.model().neg_log_likelihood, fit.neg_log_likelihood, rtol=1e-9
            )


@pytest.mark.parametrize("family", ["rms", "pkk", "dismm"])
@pytest.mark.parametrize("positive_work", [False, True])
def test_every_cube_point_is_a_feasible_profile(family, positive_work):
    from jaxswing.profiles._families import is_feasible

    u = np.vstack(
        [
            hilo.design(hilo.n_dims(family), 256, 0),
            np.zeros(hilo.n_dims(family)),
            np.ones(hilo.n_dims(family)),
        ]
    )
    params = hilo.to_params(family, u, positive_work)
    assert all(is_feasible(family, p, positive_work, hilo.HILO_BOUNDS) for p in params)
    if positive_work:
        assert np.all(params[:, : {"rms": 3, "pkk": 2, "dismm": 4}[family]] >= 0)


def _synthetic_prior(family, n):
    u = hilo.design(hilo.n_dims(family), n, seed=0)
    return u, _quadratic(u, np.full(u.shape[1], 0.35))


@pytest.mark.parametrize("strategy", hilo.STRATEGIES)
def test_state_survives_stop_and_resume(tmp_path, strategy):
    family, n = "pkk", 256
    _, prior = _synthetic_prior(family, n)
    rng = np.random.default_rng(0)
    state = hilo.new_state(strategy, family, False, 1.2, 7, n, 0, prior)
    straight = hilo.optimiser_of(state)
    proposals = []
    for _ in range(7):
        i = straight.ask()
        cost = float(prior[i] + 0.05 * rng.standard_normal())
        straight.tell(i, cost)
        hilo.record_trial(state, i, cost)
        hilo.save_state(tmp_path / "state.json", state)  # stop here …
        state = hilo.load_state(tmp_path / "state.json")  # … and resume
        proposals.append(i)
    resumed = hilo.optimiser_of(state)
    assert resumed.ask() == straight.ask()
    assert [t["index"] for t in state["trials"]] == proposals
    assert resumed.recommend() == straight.recommend()


def test_corrupt_state_is_refused(tmp_path):
    path = tmp_path / "state.json"
    path.write_text("{not json")
    with pytest.raises(hilo.StateError):
        hilo.load_state(path)
    path.write_text(json.dumps({"schema": hilo.SCHEMA, "strategy": "bo", "family": "xyz"}))
    with pytest.raises(hilo.StateError):
        hilo.load_state(path)


def test_bo_prior_finds_the_optimum_of_a_person_its_prior_describes():
    family, n = "rms", 512
    u, prior = _synthetic_prior(family, n)
    rng = np.random.default_rng(3)
    opt = hilo.Optimiser("bo-prior", u, prior, seed=0)
    for _ in range(8):
        i = opt.ask()
        opt.tell(i, prior[i] + 0.05 * rng.standard_normal())
    assert prior[opt.recommend()] - prior.min() < 0.02


def test_a_proposal_takes_under_a_second():
    import time

    u, prior = _synthetic_prior("dismm", 1024)
    opt = hilo.Optimiser("bo-prior", u, prior, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(25):
        i = int(rng.integers(len(u)))
        opt.tell(i, prior[i] + 0.05 * rng.standard_normal())
    opt.ask()  # compile
    opt.tell(3, prior[3])
    t = time.perf_counter()
    opt.ask()
    assert time.perf_counter() - t < 1.0


# --- the scripts ------------------------------------------------------------------------------
def _run(*args, timeout=900):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def test_benchmark_quick_writes_its_json():
    proc = _run("sweeps/hilo_benchmark.py", "--quick", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["synthetic"] is True
    assert len(doc["results"]) == 4 * 3 * 3
    cells = {(r["strategy"], r["family"], r["mismatch_spearman"]) for r in doc["results"]}
    assert ("bo-prior", "DISMM", -0.57) in cells and ("random", "PKK", 0.0) in cells
    for r in doc["results"]:
        assert r["people"] == 1 and r["seeds"] == 1
        assert r["regret_10_pp"] is not None and r["regret_10_pp"] >= 0
        assert r["regret_20_pp"] is None  # 10 trials only
    assert doc["max_spearman_error"] < 0.02
    assert 0 < doc["seconds_per_proposal"] < 1.0
    assert doc["timing_s"]["total"] > doc["timing_s"]["simulation"] > 0


def test_benchmark_bad_option_exits_2():
    proc = _run("sweeps/hilo_benchmark.py", "--design", "100")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1


FREQ = 1.2


def _write_captures(out: Path, levels: dict[str, float], seed: int):
    """SYNTHETIC captures for every name in the session's manifest not yet on disk, with
    eq. 5 vs NE planted at `levels` (profile name -> fraction)."""
    import shutil
    import tempfile

    sys_path = str(REPO / "sweeps")
    import sys

    if sys_path not in sys.path:
        sys.path.insert(0, sys_path)
    import synthetic_session

    manifest = json.loads((out / "session.json").read_text())
    names = {
        "mvc_rf.csv": manifest["mvc"]["rf"],
        "mvc_bf.csv": manifest["mvc"]["bf"],
        "ne_120.csv": manifest["baselines"]["NE"][f"{FREQ:g}"],
        "za_120.csv": manifest["baselines"]["ZA"][f"{FREQ:g}"],
    }
    # The generator plants the paper's six profile names only: the one trial without its
    # capture yet is generated as "PKK" at its level and saved under its own name.
    missing = [t for t in manifest["trials"] if not (out / t["files"][0]).exists()]
    assert len(missing) == 1
    names["pkk_120_1.csv"] = missing[0]["files"][0]
    plant = {
        "vs_no_exo": {"PKK": {FREQ: levels[missing[0]["profile"]]}},
        "za_over_ne": {FREQ: 1.05},
    }
    with tempfile.TemporaryDirectory() as tmp:
        synthetic_session.generate(Path(tmp), plant, seed, 1000.0, 21.0, "plain", 0.0, repeats=1)
        for generated, name in names.items():
            if not (out / name).exists():
                (out / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(Path(tmp) / generated, out / name)


def _session(plan: Path, out: Path, resume: bool):
    from hardware_bridge import cli
    from hardware_bridge import session as bridge_session

    argv = [plan, "--out", out, "--yes", "--sim", "--sim-clock", "simulated"]
    argv += ["--resume"] if resume else []
    options = cli.parse_session_options([*map(str, argv), "--no-status", "--ramp-s", "0.2"])
    return bridge_session.run_session(options)


def test_trial_prior_is_zero_for_a_zero_profile_and_matches_one_trial_by_hand():
    """The EMG prior of a profile with zero torques is ZA itself (0, exactly: the same trial),
    and an assisting profile's equals the trial simulated alone, outside the batch."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxswing.models import Subject, natural_frequency
    from jaxswing.problems import calibrate
    from jaxswing.profiles import (
        batch_trial,
        params_from_dict,
        profile_document,
        profile_table,
        rig_law,
        ticks_for,
        worn_device,
    )

    zero = params_from_dict("pkk", {"V1": 0.0, "V2": 0.0, "S": 5.0, "W": 2.0})
    assist = params_from_dict("pkk", {"V1": 2.0, "V2": 0.0, "S": 5.0, "W": 2.0})
    s = hilo.trial_prior("pkk", [zero, assist], False, FREQ)
    assert s[0] == pytest.approx(0.0, abs=1e-12)

    subject = Subject()
    models, _ = calibrate([FREQ], dataclasses.replace(subject, segment_model="winter").muscle_leg())
    model = jax.tree.map(lambda x: x[0], models)
    law = rig_law(subject.device)
    doc = profile_document(
        None,
        "pkk",
        False,
        FREQ,
        FREQ * float(natural_frequency()),
        {"V1": 2.0, "V2": 0.0, "S": 5.0, "W": 2.0},
        provenance={"model": "muscle", "cost": "test"},
    )
    table = profile_table(doc)
    rows = [
        (model, worn_device(subject.device), np.zeros_like(table), law, 1.0),
        (model, worn_device(subject.device, 1.0), table, law, 1.0),
    ]
    batch = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, float) for x in xs]), *rows)
    n_ticks = ticks_for([model.controller.swing_time_s], law.rate_hz)
    emg = np.asarray(batch_trial(n_ticks, True).fn(batch)[0]["emg_metric"])
    assert s[1] == pytest.approx(emg[1] / emg[0] - 1, rel=1e-9)
    assert abs(s[1]) > 1e-3


def test_session_round_trip(tmp_path):
    from jaxswing.models import natural_frequency
    from jaxswing.profiles import profile_document, write_profile

    out = tmp_path
    first = profile_document(
        "PKK-start",
        "pkk",
        False,
        FREQ,
        FREQ * float(natural_frequency()),
        {"V1": 2.0, "V2": 0.0, "S": 5.0},
        provenance={"model": "muscle", "cost": "eq3"},
    )
    write_profile(out / "profiles" / "PKK-start_120.json", first)
    plan = {
        "schema": "hardware_bridge.plan/1",
        "subject": "S01",
        "profiles": ["profiles/PKK-start_120.json"],
        "repeats": 1,
        "baselines": ["NE", "ZA"],
        "trial_s": 2,
        "rest_s": 0,
        "order": "as-listed",
    }
    (out / "start_plan.json").write_text(json.dumps(plan))
    assert _session(out / "start_plan.json", out, resume=False) == 0
    _write_captures(out, {"PKK-start": -0.1}, seed=1)

    # No ZA baseline at another frequency; an unknown family: one line, exit 2.
    bad = _run("sweeps/hilo.py", "next", out, "--family", "PKK", "--freq", "0.9")
    assert bad.returncode == 2 and "no ZA baseline" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    bad = _run("sweeps/hilo.py", "next", out, "--family", "XYZ", "--freq", "1.2")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1

    proc = _run("sweeps/hilo.py", "next", out, "--family", "PKK", "--freq", "1.2", "--design", "32")
    assert proc.returncode == 0, proc.stderr
    state = json.loads((out / "hilo_PKK_120.json").read_text())
    assert state["pending"]["profile"] == "PKK-hilo01" and state["trials"] == []
    # The default prior is the trial simulation's EMG change, on every design point.
    assert state["prior_kind"] == "emg" and len(state["prior"]) == 32
    assert all(abs(v) < 1 for v in state["prior"])
    grown = json.loads((out / "plan.json").read_text())
    assert grown["profiles"][-1] == "profiles/PKK-hilo01_120.json"
    proposed = json.loads((out / grown["profiles"][-1]).read_text())["provenance"]
    assert proposed["simulation_prediction_kind"] == "emg"
    assert proposed["simulation_prediction"] == state["prior"][state["pending"]["index"]]
    # A second next before the proposal was played refuses.
    again = _run("sweeps/hilo.py", "next", out, "--family", "PKK", "--freq", "1.2")
    assert again.returncode == 2 and "PKK-hilo01" in again.stderr

    assert _session(out / "plan.json", out, resume=True) == 0
    attempts = (out / "attempts.csv").read_text()
    assert "trial_04_PKK-hilo01_120_rep1" in attempts and "done" in attempts
    _write_captures(out, {"PKK-start": -0.1, "PKK-hilo01": -0.2}, seed=2)

    proc = _run("sweeps/hilo.py", "next", out, "--family", "PKK", "--freq", "1.2")
    assert proc.returncode == 0, proc.stderr
    state = json.loads((out / "hilo_PKK_120.json").read_text())
    assert len(state["trials"]) == 1
    # eq. 5 vs ZA of a planted −20 % vs NE with ZA 5 % above NE: 0.8/1.05 − 1.
    assert state["trials"][0]["cost"] == pytest.approx(0.8 / 1.05 - 1, abs=0.01)
    assert state["pending"]["profile"] == "PKK-hilo02"

    best = _run("sweeps/hilo.py", "best", out)
    assert best.returncode == 0, best.stderr
    line = json.loads(best.stdout.splitlines()[0])
    assert line["trials"] == 1 and set(line["params"]) == {"V1", "V2", "S", "W"}
    assert (out / "hilo_PKK_120.png").stat().st_size > 0

    (out / "hilo_PKK_120.json").write_text("{corrupt")
    bad = _run("sweeps/hilo.py", "next", out, "--family", "PKK", "--freq", "1.2")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
