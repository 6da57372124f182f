"""Generate a SYNTHETIC EMG session (captures + manifest) with known, planted reductions.

    python sweeps/synthetic_session.py --out DIR [--seed N] [--plant FILE_OR_JSON]
        [--rate-hz 2000] [--duration-s 30] [--format plain|delsys] [--repeat-spread 0.02]
        [--simulation SUMMARY.json]
    python sweeps/synthetic_session.py --into SESSION.json [--seed N] ...

Writes `DIR/session.json` (a manifest for `sweeps/hardware_compare.py`, with
`"synthetic": true`), `DIR/plant.json` (the planted truth: eq. 5 vs NE and vs ZA and the repeat
spread per profile and frequency), and the captures: `mvc_rf.csv`, `mvc_bf.csv`, `ne_<pct>.csv`,
`za_<pct>.csv` and `<profile>_<pct>_<repeat>.csv` (pct = round(100·k)). Nothing here is
measured; every file says so in the manifest, and every output made from it is labelled.

**Signal model.** Each muscle's raw EMG is band-limited Gaussian noise (white noise through a
2nd-order 30–300 Hz Butterworth band-pass, unit variance) multiplied by an activation envelope, plus
a DC offset and a slow motion artefact (0.7 Hz, 2 mV) that the pipeline's 20 Hz high-pass must
remove. The activation during swinging is a floor plus periodic bursts locked to the swing: forward
swings last 1/(k·NF) s (docs/models.md, "Conventions"), the RF bursts early in the forward swing
(and a little at the end of the backward swing), the BF at the reversal at the end of the forward
swing, from a random start phase, each cycle's burst height varying by a few percent. Two things a
real capture has are held fixed, because each would move a 30 s capture's level by about 1 % at
random and blur a 1-point test: every capture's activation shape is scaled to the RMS of the average
cycle (so the start phase and the cycle-to-cycle variation leave the level alone), and the noise
carrier's own slow amplitude fluctuation is divided out (by its 20 Hz rectified envelope). The MVC
captures are 6 s: rest, a 2.5 s contraction at full activation, rest.

**Planting.** Every capture's activation is a level × a shape. At frequency k: NE has level
`base(k)`, ZA `za_over_ne(k)·base(k)`, profile p's repeats `(1 + r_NE(p, k))·base(k)·(1 ± d/2)`
with d the relative repeat spread. Scaling the raw signal scales its envelope and RMS exactly,
so eq. 5 on the repeats' mean gives r_NE vs NE and (1 + r_NE)/za_over_ne − 1 vs ZA, up to the
noise of a finite capture (well under a percentage point at 30 s). Both muscles get the same
factor, so the combined activity scales by it too.

**`--plant`** (a JSON file or an inline JSON string): `{"vs_no_exo": {"RMS": {"0.8": -0.2, ...},
...}, "za_over_ne": {"0.8": 1.07, ...}, "repeat_spread": 0.02}`; instead of `za_over_ne` one may
give `"vs_unpowered"` with the same shape as `vs_no_exo` (it must be consistent with one ZA
capture per frequency). The profiles and frequencies in `vs_no_exo` are the session's trials.
Default: the paper's Table 2 vs NE, and the ZA/NE ratio implied by Tables 2 and 3.

**`--into SESSION.json`**: the captures a session manifest (`hardware_bridge session`'s
`session.json`, `"synthetic": true` because it ran `--sim`) names, saved under those names, with
the paper's Table 2 planted at its cells; nothing already there is overwritten.

Exit status 2 with a one-line message for bad options.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import signal

NATURAL_FREQUENCY_HZ = math.sqrt(9.8 / 0.365) / math.pi  # docs/models.md, NF ≈ 1.649 Hz
PROFILES = ("RMS", "PKK", "DISMM", "RMS-PW", "PKK-PW", "DISMM-PW")
MVC_DURATION_S = 6.0
DC_OFFSET_V = {"rf": 3e-3, "bf": -2e-3}
ARTEFACT_V, ARTEFACT_HZ = 2e-3, 0.7
# Envelope amplitude (V) at full activation, and the NE swing level as a fraction of it at 100 %
# NF: more activity at faster swings, as a person must move the leg harder.
MVC_AMPLITUDE_V = {"rf": 1.2e-3, "bf": 0.9e-3}
NE_LEVEL = {"rf": 0.22, "bf": 0.18}
CYCLE_JITTER = 0.04


class BadInput(Exception):
    """A user error: one line, exit status 2."""


def paper_plant() -> dict:
    """The default plant: Table 2 vs NE, and per frequency the ZA/NE ratio of Tables 2–3."""
    from hardware_analysis import paper

    za_over_ne = {}
    for k in paper.FREQUENCY_FACTORS:
        ratios = [(1 + paper.TABLE2[p][k]) / (1 + paper.TABLE3[p][k]) for p in paper.PROFILES]
        za_over_ne[k] = float(np.mean(ratios))
    return {
        "vs_no_exo": {p: dict(paper.TABLE2[p]) for p in paper.PROFILES},
        "za_over_ne": za_over_ne,
    }


def _freq_table(doc, what: str) -> dict[float, float]:
    if not isinstance(doc, dict) or not doc:
        raise BadInput(f"--plant: {what} must be an object {{frequency factor: number}}")
    out = {}
    for k, v in doc.items():
        try:
            kf = round(float(k), 6)
        except ValueError:
            raise BadInput(f"--plant: {what}: {k!r} is not a frequency factor") from None
        if not (math.isfinite(kf) and kf > 0):
            raise BadInput(f"--plant: {what}: frequency factor {k!r} must be positive")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise BadInput(f"--plant: {what}.{k}: expected a number, got {v!r}")
        out[kf] = float(v)
    return out


def parse_plant(text: str | None) -> dict:
    """`--plant` → `{"vs_no_exo": {profile: {k: r}}, "za_over_ne": {k: ratio}, "repeat_spread"}`."""
    if text is None:
        return paper_plant()
    path = Path(text)
    try:
        raw = path.read_text(encoding="utf-8") if not text.lstrip().startswith("{") else text
    except OSError as exc:
        raise BadInput(f"--plant: cannot read {text}: {exc.strerror or exc}") from None
    try:
        doc = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise BadInput(f"--plant: not JSON ({exc.msg})") from None
    if not isinstance(doc, dict) or "vs_no_exo" not in doc:
        raise BadInput('--plant: expected {"vs_no_exo": {PROFILE: {FREQ: fraction}}, ...}')
    if not isinstance(doc["vs_no_exo"], dict) or not doc["vs_no_exo"]:
        raise BadInput("--plant: vs_no_exo must name at least one profile")
    vs_ne = {}
    for p, table in doc["vs_no_exo"].items():
        if p not in PROFILES:
            raise BadInput(
                f"--plant: unknown profile {p!r} (expected one of {', '.join(PROFILES)})"
            )
        vs_ne[p] = _freq_table(table, f"vs_no_exo.{p}")
        if any(r <= -1 for r in vs_ne[p].values()):
            raise BadInput(f"--plant: vs_no_exo.{p}: a change must be above -1 (-100 %)")
    freqs = sorted({k for t in vs_ne.values() for k in t})
    if "za_over_ne" in doc:
        za = _freq_table(doc["za_over_ne"], "za_over_ne")
    elif "vs_unpowered" in doc:
        za = {}
        for k in freqs:
            ratios = []
            for p, table in vs_ne.items():
                if k in table:
                    try:
                        r_za = _freq_table(doc["vs_unpowered"][p], f"vs_unpowered.{p}")[k]
                    except (KeyError, TypeError):
                        raise BadInput(f"--plant: vs_unpowered.{p} lacks frequency {k:g}") from None
                    ratios.append((1 + table[k]) / (1 + r_za))
            if max(ratios) - min(ratios) > 1e-3 * max(ratios):
                raise BadInput(
                    f"--plant: at {k:g} the vs_no_exo and vs_unpowered values need different ZA "
                    "levels; one ZA capture per frequency cannot plant them all"
                )
            za[k] = float(np.mean(ratios))
    else:
        default = paper_plant()["za_over_ne"]
        za = {k: default.get(k, 1.0) for k in freqs}
    missing = [k for k in freqs if k not in za]
    if missing:
        raise BadInput(f"--plant: za_over_ne lacks frequency {missing[0]:g}")
    if any(v <= 0 for v in za.values()):
        raise BadInput("--plant: za_over_ne must be positive")
    plant = {"vs_no_exo": vs_ne, "za_over_ne": za}
    if "repeat_spread" in doc:
        plant["repeat_spread"] = doc["repeat_spread"]
    return plant


# --- signals ------------------------------------------------------------------------------------
def _bump(phase, centre, kappa):
    # Periodic bump (von Mises shape, peak 1) over the swing cycle phase in [0, 1).
    return np.exp(kappa * (np.cos(2 * np.pi * (phase - centre)) - 1.0))


def swing_activation(t_s, freq_factor, rng):
    """Activation shape (peak about 1) of RF and BF over swinging at `freq_factor` × NF."""
    cycle_s = 2.0 / (freq_factor * NATURAL_FREQUENCY_HZ)  # forward + backward swing
    phase0 = rng.uniform()
    phase = t_s / cycle_s + phase0
    cycle = np.floor(phase).astype(int)
    phase -= cycle
    n_cycles = cycle.max() + 1
    # Burst height varies cycle to cycle; normalised so the capture's mean square is unchanged.
    height = (1.0 + CYCLE_JITTER * rng.standard_normal(n_cycles))[cycle]
    rf = 0.15 + height * (_bump(phase, 0.08, 12.0) + 0.35 * _bump(phase, 0.93, 20.0))
    bf = 0.15 + height * (_bump(phase, 0.45, 12.0) + 0.30 * _bump(phase, 0.60, 20.0))
    # The capture's start phase and its cycles' heights would move its RMS by about 1 %; the
    # level is what we plant, so fix each shape's RMS at its value over whole, average cycles.
    reference = _reference_rms(freq_factor)
    return {m: a * (reference[m] / np.sqrt(np.mean(a**2))) for m, a in (("rf", rf), ("bf", bf))}


def _reference_rms(freq_factor):
    phase = np.linspace(0.0, 1.0, 4000, endpoint=False)
    rf = 0.15 + _bump(phase, 0.08, 12.0) + 0.35 * _bump(phase, 0.93, 20.0)
    bf = 0.15 + _bump(phase, 0.45, 12.0) + 0.30 * _bump(phase, 0.60, 20.0)
    return {"rf": np.sqrt(np.mean(rf**2)), "bf": np.sqrt(np.mean(bf**2))}


def mvc_activation(t_s, muscle_active):
    """Rest, ramp to full activation in 0.3 s, hold 2.5 s, ramp down, rest."""
    on = np.clip((t_s - 1.5) / 0.3, 0, 1) * np.clip((4.3 - t_s) / 0.3, 0, 1)
    rest = 0.02
    return {
        m: rest + (1 - rest) * on if m == muscle_active else np.full_like(t_s, rest)
        for m in ("rf", "bf")
    }


def raw_emg(activation, t_s, rate_hz, rng):
    """Raw EMG (V) per muscle: activation × band-limited noise + DC + motion artefact."""
    sos = signal.butter(2, [30.0, min(300.0, 0.4 * rate_hz)], "bandpass", fs=rate_hz, output="sos")
    smooth = signal.butter(2, 20.0, "lowpass", fs=rate_hz, output="sos")
    out = {}
    for m, a in activation.items():
        noise = signal.sosfilt(sos, rng.standard_normal(len(t_s) + 2000))[2000:]  # settled
        # Stabilise the carrier's amplitude: divide by its own 20 Hz rectified envelope, so the
        # only slow amplitude change is the planted activation (a raw Gaussian carrier adds
        # about ±1 % of random level per 30 s capture, which would blur a 1 pp test).
        local = signal.sosfiltfilt(smooth, np.abs(noise))
        noise /= np.maximum(local, 0.2 * local.mean())
        noise /= noise.std()
        artefact = ARTEFACT_V * np.sin(2 * np.pi * ARTEFACT_HZ * t_s + rng.uniform(0, 2 * np.pi))
        out[m] = MVC_AMPLITUDE_V[m] * a * noise + DC_OFFSET_V[m] + artefact
    return out


def write_capture(path: Path, t_s, emg_v, fmt: str) -> None:
    """Write a capture as plain `time_s,rf,bf` (V) or as an EMGworks-like export (mV)."""
    n = len(t_s)
    if fmt == "plain":
        header = "time_s,rf,bf\n"
        block = np.column_stack([t_s, emg_v["rf"], emg_v["bf"]])
        row = "%.6f,%.7g,%.7g\n"
    else:
        rate = (n - 1) / (t_s[-1] - t_s[0])
        header = "".join(
            f"Label: {label} Sampling frequency: {rate:.6g} Number of points: {n} start: 0 "
            "Unit: mV Domain Unit: s\n"
            for label in ("R RECTUS FEMORIS: EMG 1", "R BICEPS FEMORIS: EMG 2")
        )
        header += "\nX[s],R RECTUS FEMORIS: EMG 1,X[s],R BICEPS FEMORIS: EMG 2\n"
        block = np.column_stack([t_s, emg_v["rf"] * 1e3, t_s, emg_v["bf"] * 1e3])
        row = "%.6f,%.7g,%.6f,%.7g\n"
    # One %-format over the whole block is far faster than np.savetxt's per-row loop.
    path.write_text(header + (row * n) % tuple(block.ravel()), encoding="utf-8")


def generate(
    out: Path,
    plant: dict,
    seed: int,
    rate_hz: float,
    duration_s: float,
    fmt: str,
    repeat_spread: float,
    simulation: str | None = None,
    repeats: int = 2,
) -> dict:
    """Write a synthetic session into `out`; return the planted truth (also `plant.json`).
    The repeats' levels are spread evenly over ±`repeat_spread`/2 (one repeat: no spread)."""
    out.mkdir(parents=True, exist_ok=True)
    seeds = iter(np.random.SeedSequence(seed).spawn(10_000))

    def rng():
        return np.random.default_rng(next(seeds))

    def capture(name, activation_of, level):
        t_s = np.arange(round(duration_of[name] * rate_hz)) / rate_hz
        generator = rng()
        act = activation_of(t_s, generator)
        emg = raw_emg({m: level[m] * act[m] for m in act}, t_s, rate_hz, generator)
        write_capture(out / name, t_s, emg, fmt)
        return name

    duration_of = _DurationOf(duration_s)
    one = {"rf": 1.0, "bf": 1.0}
    manifest = {
        "subject": f"SYNTH-{seed}",
        "synthetic": True,
        "mvc": {},
        "baselines": {},
        "trials": [],
    }
    for m in ("rf", "bf"):
        duration_of[f"mvc_{m}.csv"] = MVC_DURATION_S
        manifest["mvc"][m] = capture(f"mvc_{m}.csv", lambda t, g, m=m: mvc_activation(t, m), one)

    vs_ne, za_over_ne = plant["vs_no_exo"], plant["za_over_ne"]
    freqs = sorted({k for table in vs_ne.values() for k in table})
    truth = {
        "synthetic": True,
        "seed": seed,
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "repeat_spread_relative": repeat_spread,
        "za_over_ne": {},
        "results": [],
    }
    manifest["baselines"] = {"NE": {}, "ZA": {}}
    for k in freqs:
        pct = round(100 * k)
        base = {m: NE_LEVEL[m] * k**2 for m in ("rf", "bf")}

        def swing(t, g, k=k):
            return swing_activation(t, k, g)

        manifest["baselines"]["NE"][f"{k:g}"] = capture(f"ne_{pct}.csv", swing, base)
        za = za_over_ne[k]
        manifest["baselines"]["ZA"][f"{k:g}"] = capture(
            f"za_{pct}.csv", swing, {m: za * base[m] for m in base}
        )
        truth["za_over_ne"][f"{k:g}"] = za
        for p in PROFILES:
            if k not in vs_ne.get(p, {}):
                continue
            level = 1.0 + vs_ne[p][k]
            files = []
            factors = np.linspace(1 + repeat_spread / 2, 1 - repeat_spread / 2, repeats)
            if repeats == 1:
                factors = np.ones(1)
            for i, factor in enumerate(factors, start=1):
                scale = level * factor
                files.append(
                    capture(f"{p.lower()}_{pct}_{i}.csv", swing, {m: scale * base[m] for m in base})
                )
            manifest["trials"].append({"profile": p, "freq_factor": k, "files": files})
            truth["results"].append(
                {
                    "profile": p,
                    "freq_factor": k,
                    "vs_no_exo": level - 1.0,
                    "vs_unpowered": level / za - 1.0,
                    "repeat_spread": {
                        "vs_no_exo": level * repeat_spread * (repeats > 1),
                        "vs_unpowered": level * repeat_spread / za * (repeats > 1),
                    },
                }
            )
    if simulation is not None:
        manifest["simulation"] = simulation
    (out / "session.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    (out / "plant.json").write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    return truth


def into_session(manifest_path: Path, seed: int, rate_hz: float, duration_s: float, fmt: str):
    """Generate the captures a session manifest (`hardware_bridge session`'s `session.json`)
    names and save each under its name, for a dry run of the comparison. Planted: the paper's
    Table 2 at the manifest's cells. Refuses a manifest not marked synthetic (its outputs would
    pass for measurements) and any capture already there (nothing is overwritten)."""
    import shutil
    import tempfile

    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInput(f"--into: cannot read {manifest_path}: {exc}") from None
    if manifest.get("synthetic") is not True:
        raise BadInput(
            f"--into: {manifest_path} is not marked synthetic: captures made here would pass for measured"
        )
    default = paper_plant()
    vs_ne, repeats = {}, 1
    for t in manifest.get("trials", []):
        k = round(float(t["freq_factor"]), 6)
        if t["profile"] not in default["vs_no_exo"]:
            raise BadInput(f"--into: no planted value for profile {t['profile']!r}")
        vs_ne.setdefault(t["profile"], {})[k] = default["vs_no_exo"][t["profile"]][k]
        repeats = max(repeats, len(t["files"]))
    if not vs_ne:
        raise BadInput(f"--into: {manifest_path} lists no trials")
    plant = {"vs_no_exo": vs_ne, "za_over_ne": default["za_over_ne"]}
    root = manifest_path.parent
    names = {}
    for m in ("rf", "bf"):
        names[f"mvc_{m}.csv"] = manifest["mvc"][m]
    for cond, prefix in (("NE", "ne"), ("ZA", "za")):
        for k, name in manifest["baselines"][cond].items():
            names[f"{prefix}_{round(100 * float(k))}.csv"] = name
    for t in manifest["trials"]:
        pct = round(100 * float(t["freq_factor"]))
        for i, name in enumerate(t["files"], start=1):
            names[f"{t['profile'].lower()}_{pct}_{i}.csv"] = name
    for name in names.values():
        if (root / name).exists():
            raise BadInput(f"--into: {root / name} exists (nothing is overwritten)")
    with tempfile.TemporaryDirectory() as tmp:
        truth = generate(Path(tmp), plant, seed, rate_hz, duration_s, fmt, 0.02, repeats=repeats)
        for generated, name in names.items():
            if (Path(tmp) / generated).exists():
                (root / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(Path(tmp) / generated, root / name)
        (root / "plant.json").write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    return truth


class _DurationOf(dict):
    """File name → duration (s); swing captures get the default."""

    def __init__(self, default_s):
        super().__init__()
        self.default_s = default_s

    def __missing__(self, key):
        return self.default_s


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="output folder")
    where.add_argument(
        "--into",
        metavar="SESSION.json",
        help="save the captures a synthetic session manifest names, under those names",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plant", help="JSON file or inline JSON (default: the paper's Tables 2-3)")
    p.add_argument("--rate-hz", type=float, default=2000.0, help="sampling rate (default 2000)")
    p.add_argument("--duration-s", type=float, default=30.0, help="swing capture length (30)")
    p.add_argument("--format", choices=("plain", "delsys"), default="plain")
    p.add_argument(
        "--repeat-spread",
        type=float,
        default=None,
        help="relative level difference between the two repeats (default 0.02)",
    )
    p.add_argument("--simulation", help="summary.json path to name in the manifest (relative)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        plant = parse_plant(args.plant)
        spread = args.repeat_spread
        if spread is None:
            spread = plant.get("repeat_spread", 0.02)
        if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not 0 <= spread < 1:
            raise BadInput(f"repeat spread must be in [0, 1), got {spread!r}")
        if not (math.isfinite(args.rate_hz) and args.rate_hz >= 200):
            raise BadInput(f"--rate-hz must be at least 200, got {args.rate_hz:g}")
        if not (math.isfinite(args.duration_s) and args.duration_s > 0):
            raise BadInput(f"--duration-s must be positive, got {args.duration_s:g}")
        if args.into is not None:
            truth = into_session(
                Path(args.into), args.seed, args.rate_hz, args.duration_s, args.format
            )
            print(f"SYNTHETIC captures for {len(truth['results'])} trials -> {args.into}")
            return 0
        out = Path(args.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BadInput(f"--out: cannot create {out}: {exc.strerror or exc}") from None
        truth = generate(
            out,
            plant,
            args.seed,
            args.rate_hz,
            args.duration_s,
            args.format,
            float(spread),
            args.simulation,
        )
    except BadInput as exc:
        print(f"synthetic_session: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"SYNTHETIC session: {len(truth['results'])} trials x 2 repeats -> {out / 'session.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
