"""Human-in-the-loop optimisation on the rig: the simulation proposes, the person decides.

    python sweeps/hilo.py next SESSION_DIR --family PKK --freq 1.2 [--strategy bo-prior]
        [--seed 0] [--design 512] [--prior emg]
    python sweeps/hilo.py best SESSION_DIR [--family PKK --freq 1.2]

`next` reads the session's manifest (`session.json`), turns the last proposal's finished
trial into a cost with the EMG pipeline (eq. 5 against the session's ZA baseline at that
frequency, the repeats' mean), tells the optimiser, and writes the next profile into
`SESSION_DIR/profiles/` and onto the end of `SESSION_DIR/plan.json`; then
`hardware_bridge session SESSION_DIR/plan.json --out SESSION_DIR --resume` plays it. The
optimiser's state is `SESSION_DIR/hilo_<FAMILY>_<pct>.json` (`jaxswing.hilo/1`); the first
`next` creates it with the simulation's prediction on the design (`--prior`): by default
the trial simulation's EMG change against ZA (`jaxswing.hilo.trial_prior`, the nominal
subject, about half a second per design point: four minutes for 512), or with `--prior pr`
eq. 4's PR of a single swing (about a minute). The plan must be `as-listed` with
`repeats: 1` (so that a new profile is a new last trial) and its profile paths must resolve
from SESSION_DIR.

`best` prints, per state file, the recommended parameters with the model's predicted
reduction (eq. 5 vs ZA) and its standard deviation, and writes `hilo_<FAMILY>_<pct>.png`:
the cost of each trial, and along each parameter the model's mean and ±2 sd band (at each
value, the best design point the model knows) beside the simulation's prediction.

Exit status 2 with one line for bad input (unknown family, no ZA baseline at the frequency,
a corrupt state file, a proposal not yet played).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

PRIOR_LABELS = {"emg": "simulation EMG vs ZA", "pr": "simulation PR"}
FAMILY_NAMES = {"RMS": ("rms", False), "PKK": ("pkk", False), "DISMM": ("dismm", False)}
FAMILY_NAMES.update({f"{k}-PW": (v[0], True) for k, v in list(FAMILY_NAMES.items())})


class BadInput(Exception):
    pass


def _family(name):
    if name.upper() not in FAMILY_NAMES:
        raise BadInput(f"unknown family {name!r}; choose from {', '.join(FAMILY_NAMES)}")
    return name.upper(), *FAMILY_NAMES[name.upper()]


def _state_path(out: Path, label: str, freq: float) -> Path:
    return out / f"hilo_{label}_{round(100 * freq)}.json"


def _manifest(out: Path, freq: float):
    """The session's manifest as `hardware_analysis.emg` reads it. Built here rather than
    with `load_manifest`, whose schema admits the paper's six profile names only (the
    comparison's tables are keyed by them), not a search's `PKK-hilo03`."""
    from hardware_analysis.emg import MUSCLES, SessionManifest, Trial, freq_key

    path = out / "session.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        manifest = SessionManifest(
            path=path,
            subject=str(doc["subject"]),
            mvc={m: out / doc["mvc"][m] for m in MUSCLES},
            baselines={
                c: {freq_key(k): out / f for k, f in doc["baselines"][c].items()}
                for c in ("NE", "ZA")
            },
            trials=tuple(
                Trial(t["profile"], freq_key(t["freq_factor"]), tuple(out / f for f in t["files"]))
                for t in doc["trials"]
            ),
            synthetic=bool(doc.get("synthetic", False)),
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise BadInput(f"{path}: not a session manifest ({type(exc).__name__}: {exc})") from None
    if freq_key(freq) not in manifest.baselines["ZA"]:
        raise BadInput(f"{path} has no ZA baseline at {freq:g} x NF")
    return manifest


def _costs(manifest, freq: float, names) -> dict[str, float]:
    """Eq. 5 vs ZA (repeats combined) of the named profiles' finished trials at `freq`."""
    from hardware_analysis.emg import EMGInputError, analyse_session, freq_key

    k = freq_key(freq)
    trials = tuple(t for t in manifest.trials if t.freq_factor == k and t.profile in names)
    if not trials:
        return {}
    try:
        doc = analyse_session(dataclasses.replace(manifest, trials=trials))
    except EMGInputError as exc:
        raise BadInput(str(exc)) from None
    return {r["profile"]: float(r["vs_unpowered"]) for r in doc["results"]}


def _plan(out: Path) -> dict:
    path = out / "plan.json"
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInput(f"{path}: cannot read the session's plan ({exc})") from None
    if plan.get("order") != "as-listed" or plan.get("repeats") != 1:
        raise BadInput(f"{path}: a hilo session needs order 'as-listed' and repeats 1")
    for entry in plan["profiles"]:
        if not (out / entry).is_file():
            raise BadInput(f"{path}: profile {entry!r} does not resolve from {out}")
    return plan


def _frequency_hz(out: Path, plan: dict, freq: float) -> float:
    for entry in plan["profiles"]:
        doc = json.loads((out / entry).read_text(encoding="utf-8"))
        if round(doc["frequency_factor"], 6) == round(freq, 6):
            return float(doc["frequency_hz"])
    raise BadInput(f"{out}/plan.json has no profile at {freq:g} x NF (so no ZA baseline)")


def _new_state(strategy, family, pw, freq, seed, n_design, prior_kind):
    import time

    from jaxswing import hilo
    from jaxswing.problems import calibrate

    u = hilo.design(hilo.n_dims(family), n_design, seed=0)
    params = hilo.to_params(family, u, pw)
    t0 = time.perf_counter()
    if prior_kind == "emg":
        print(
            f"hilo: the trial simulation's EMG prediction on {n_design} design points "
            "(about half a second each, once per session)",
            flush=True,
        )
        prior = hilo.trial_prior(family, params, pw, freq)
    else:
        models, _ = calibrate([freq])
        prior = hilo.simulation_prior(models, family, params)[0]
    print(f"hilo: the simulation's prediction took {time.perf_counter() - t0:.0f} s", flush=True)
    return hilo.new_state(strategy, family, pw, freq, seed, n_design, 0, prior, prior_kind)


def cmd_next(args) -> int:
    from jaxswing import hilo
    from jaxswing.profiles import profile_document, write_profile

    label, family, pw = _family(args.family)
    out = Path(args.session_dir)
    manifest = _manifest(out, args.freq)
    plan = _plan(out)
    freq_hz = _frequency_hz(out, plan, args.freq)
    path = _state_path(out, label, args.freq)
    if path.exists():
        try:
            state = hilo.load_state(path)
        except hilo.StateError as exc:
            raise BadInput(str(exc)) from None
        if state["strategy"] != args.strategy and args.strategy_given:
            raise BadInput(f"{path} runs {state['strategy']!r}, not {args.strategy!r}")
    else:
        state = _new_state(args.strategy, family, pw, args.freq, args.seed, args.design, args.prior)
    pending = state.get("pending")
    if pending is not None:
        cost = _costs(manifest, args.freq, {pending["profile"]}).get(pending["profile"])
        if cost is None:
            raise BadInput(
                f"{pending['profile']} ({pending['file']}) has no finished trial with its EMG "
                "yet: play it (hardware_bridge session … --resume), save the capture, then next"
            )
        hilo.record_trial(state, pending["index"], cost, profile=pending["profile"])
        state["pending"] = None
    opt = hilo.optimiser_of(state)
    index = opt.ask()
    n = len(state["trials"]) + 1
    name = f"{label}-hilo{n:02d}"
    params = hilo.params_at(state, index)
    prior = state["prior"]
    doc = profile_document(
        name,
        family,
        pw,
        args.freq,
        freq_hz,
        dict(zip(_names(family), params.tolist())),
        provenance={
            "model": "muscle",
            "cost": "hilo",
            "simulation_prediction": None if prior is None else prior[index],
            "simulation_prediction_kind": _prior_kind(state),
            "strategy": state["strategy"],
            "trial": n,
        },
    )
    entry = f"profiles/{name}_{round(100 * args.freq)}.json"
    write_profile(out / entry, doc)
    plan["profiles"].append(entry)
    tmp = out / "plan.json.tmp"
    tmp.write_text(json.dumps(plan, indent=2) + "\n", encoding="utf-8")
    tmp.replace(out / "plan.json")
    state["pending"] = {"index": index, "profile": name, "file": entry}
    hilo.save_state(path, state)
    told = len(state["trials"])
    print(f"hilo: {told} trials told; next {name}: {doc['params']} -> {entry}")
    print(f"hilo: play it with: hardware_bridge session {out}/plan.json --out {out} --resume")
    return 0


def _prior_kind(state):
    # States written before the kind was recorded hold PR.
    return None if state["prior"] is None else state.get("prior_kind") or "pr"


def _names(family):
    from hardware_bridge.profile import FAMILY_PARAMS

    names = FAMILY_PARAMS[family][0] + FAMILY_PARAMS[family][1]
    return names + (("W",) if family == "pkk" else ())


def _report(path: Path):
    from jaxswing import hilo

    try:
        state = hilo.load_state(path)
    except hilo.StateError as exc:
        raise BadInput(str(exc)) from None
    if not state["trials"]:
        raise BadInput(f"{path}: no trial told yet (run next after the first trial)")
    opt = hilo.optimiser_of(state)
    index = opt.recommend()
    family = state["family"]
    u = opt.candidates
    if opt.strategy.startswith("bo") and len(opt.indices) >= 2:
        sc = None if state["prior"] is None else np.asarray(state["prior"])
        mean, sd = opt.predict(u, sc if opt.strategy == "bo-prior" else None)
    else:
        mean, sd = None, None
    params = hilo.params_at(state, index)
    line = {
        "state": path.name,
        "strategy": state["strategy"],
        "family": family,
        "freq_factor": state["freq_factor"],
        "trials": len(state["trials"]),
        "params": dict(zip(_names(family), [round(float(v), 4) for v in params])),
        "predicted_vs_unpowered": None if mean is None else float(mean[index]),
        "predicted_sd": None if sd is None else float(sd[index]),
    }
    _figure(path.with_suffix(".png"), state, opt, mean, sd)
    return line


def _figure(png: Path, state, opt, mean, sd):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxswing import hilo

    family = state["family"]
    names = _names(family)[: hilo.n_dims(family)]
    params = hilo.to_params(family, opt.candidates, state["positive_work"])
    prior = None if state["prior"] is None else np.asarray(state["prior"])
    fig, axes = plt.subplots(1, 1 + len(names), figsize=(3.2 * (1 + len(names)), 3))
    costs = [100 * t["cost"] for t in state["trials"]]
    axes[0].plot(range(1, len(costs) + 1), costs, "o-")
    axes[0].set(xlabel="trial", ylabel="EMG vs ZA (%)", title=f"{state['strategy']} search")
    for j, (ax, name) in enumerate(zip(axes[1:], names)):
        x = params[:, j]
        bins = np.linspace(x.min(), x.max(), 13)
        which = np.clip(np.digitize(x, bins) - 1, 0, 11)
        centres = 0.5 * (bins[1:] + bins[:-1])
        if mean is not None:
            best = [np.flatnonzero(which == b) for b in range(12)]
            pick = [b[np.argmin(mean[b])] if len(b) else None for b in best]
            ok = [i for i, p in enumerate(pick) if p is not None]
            m = np.array([100 * mean[pick[i]] for i in ok])
            s = np.array([100 * sd[pick[i]] for i in ok])
            ax.plot(centres[ok], m, label="model mean")
            ax.fill_between(centres[ok], m - 2 * s, m + 2 * s, alpha=0.3, label="±2 sd")
        if prior is not None:
            sim = [100 * prior[which == b].min() for b in range(12) if np.any(which == b)]
            ax.plot(
                centres[[b for b in range(12) if np.any(which == b)]],
                sim,
                "--",
                label=PRIOR_LABELS[_prior_kind(state)],
            )
        ax.plot(params[opt.indices, j], costs, "k.", label="trials")
        ax.set(xlabel=name, title=f"best over the others: {name}")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def cmd_best(args) -> int:
    out = Path(args.session_dir)
    if args.family is not None:
        label = _family(args.family)[0]
        paths = [_state_path(out, label, args.freq)]
        if not paths[0].exists():
            raise BadInput(f"no state {paths[0]}")
    else:
        paths = sorted(out.glob("hilo_*_*.json"))
        if not paths:
            raise BadInput(f"{out} holds no hilo state (run next first)")
    for path in paths:
        print(json.dumps(_report(path)))
    return 0


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    nxt = sub.add_parser("next")
    nxt.add_argument("session_dir")
    nxt.add_argument("--family", required=True)
    nxt.add_argument("--freq", type=float, required=True, help="frequency factor (× NF)")
    nxt.add_argument("--strategy", default=None, choices=("bo-prior", "bo", "cma", "random"))
    nxt.add_argument("--seed", type=int, default=0)
    nxt.add_argument("--design", type=int, default=512, help="design points (2^k)")
    nxt.add_argument(
        "--prior",
        default="emg",
        choices=("emg", "pr"),
        help="the simulation's prediction: the trial's EMG change (default) or eq. 4's PR",
    )
    best = sub.add_parser("best")
    best.add_argument("session_dir")
    best.add_argument("--family", default=None)
    best.add_argument("--freq", type=float, default=1.2)
    args = p.parse_args(argv)
    if args.command == "next":
        args.strategy_given = args.strategy is not None
        args.strategy = args.strategy or "bo-prior"
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    # Every `next` is a new process: reuse its compiled programs from the last one.
    import jaxswing

    jaxswing.enable_compilation_cache()
    try:
        return cmd_next(args) if args.command == "next" else cmd_best(args)
    except BadInput as exc:
        print(f"hilo: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
