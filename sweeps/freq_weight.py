"""The main job: optimise, validate and export swing-assistance profiles across frequencies.

    python sweeps/freq_weight.py [--out results] [--freqs 0.8,0.9,1.1,1.2] [--stages pendulum]
        [--subject FILE.toml] [--smoke]

Stages: pendulum, muscle, profiles, trials (the default run), and robust (designs for a
population of subjects; asked for by name, e.g. `--stages robust` after a default run).

Writes DIR/summary.json (schema jaxswing.summary/1) and DIR/figures/. A stage run on its
own updates only its own keys of an existing summary, so nothing earlier is lost (unless the
subject changed: then the earlier stages' results are not reused).

Frequency factors must lie in `FREQUENCY_FACTOR_RANGE` (0.6–1.4 of NF), where the PID
calibration is checked to meet the metronome timing; others are refused up front. A subject
file (`jaxswing/models/_subject.py`; default: the paper's subject) that cannot be used is
refused in one line. Both exit with status 2.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import sys
import time
from pathlib import Path

STAGES = ("pendulum", "muscle", "profiles", "trials", "robust")
# The robust stage designs and judges on thousands of simulated subjects (minutes to tens of
# minutes on a laptop): asked for by name (`--stages robust`), not part of the default run.
DEFAULT_STAGES = ("pendulum", "muscle", "profiles", "trials")
# Stages that start from the profiles stage's results.
NEEDS_PROFILES = ("trials", "robust")
SCHEMA = "jaxswing.summary/1"
FREQUENCY_FACTOR_RANGE = (0.6, 1.4)
"""Frequency factors of NF the job accepts: the calibration meets the timing over this range
(checked in tests/test_subject.py); outside it the PID swing is not known to be a swing."""


class BadInput(Exception):
    """A user error: reported in one line, exit status 2."""


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument(
        "--freqs",
        default=None,
        help="frequency factors of NF, comma list (default 0.8,0.9,1.1,1.2; smoke 0.8,1.2)",
    )
    p.add_argument(
        "--stages",
        default=",".join(DEFAULT_STAGES),
        help=f"comma list of {', '.join(STAGES)} (default: all but robust), run in that order",
    )
    p.add_argument("--costs", default=None, help="pendulum costs, comma list (default: all six)")
    p.add_argument(
        "--subject",
        default=None,
        help="subject and device TOML file (default: the paper's subject, "
        "jaxswing/models/subjects/paper.toml)",
    )
    p.add_argument(
        "--robust-objective",
        default="mean",
        help="robust stage: the design's objective over subjects, mean or cvar90 (default mean)",
    )
    p.add_argument(
        "--spread-scale",
        type=float,
        default=2.0,
        help="robust stage: the design population's spreads, in multiples of the validation's "
        "(default 2)",
    )
    p.add_argument("--smoke", action="store_true", help="tiny and fast, for tests")
    p.add_argument(
        "--cpu-devices",
        type=int,
        default=0,
        help="split the CPU into this many JAX devices, batches sharded over them "
        "(default 0: one per core; 1: a single device)",
    )
    args = p.parse_args(argv)
    if args.freqs is None:
        args.freqs = "0.8,1.2" if args.smoke else "0.8,0.9,1.1,1.2"
    try:
        args.freqs = [float(x) for x in args.freqs.split(",") if x.strip()]
    except ValueError:
        raise BadInput(f"--freqs: cannot parse {args.freqs!r} as a comma list of numbers")
    if args.cpu_devices < 0:
        raise BadInput(
            f"--cpu-devices: must be 0 (one per core) or positive, got {args.cpu_devices}"
        )
    if not args.freqs:
        raise BadInput("--freqs: empty list")
    lo, hi = FREQUENCY_FACTOR_RANGE
    for k in args.freqs:
        if not math.isfinite(k) or k <= 0:
            raise BadInput(f"--freqs: frequency factor must be positive and finite, got {k}")
        if not lo <= k <= hi:
            raise BadInput(
                f"--freqs: frequency factor {k:g} is outside the supported range [{lo:g}, {hi:g}] "
                "of NF (where the calibrated swing meets the metronome timing)"
            )
    args.stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    for s in args.stages:
        if s not in STAGES:
            raise BadInput(f"--stages: unknown stage {s!r}; choose from {', '.join(STAGES)}")
    args.stages = [s for s in STAGES if s in args.stages]
    if args.robust_objective not in ("mean", "cvar90"):
        raise BadInput(f"--robust-objective: {args.robust_objective!r}; choose mean or cvar90")
    if not math.isfinite(args.spread_scale) or args.spread_scale < 0:
        raise BadInput(f"--spread-scale: must be finite and ≥ 0, got {args.spread_scale}")
    return args


def check_prerequisites(args, summary):
    """A stage that starts from the profiles' results, asked for without the profiles stage
    and without its results in the output folder, is refused before anything runs."""
    if "profiles" in args.stages:
        return
    have = {e.get("freq_factor") for e in summary.get("profiles", [])}
    lacking = [k for k in args.freqs if k not in have]
    for stage in NEEDS_PROFILES:
        if stage in args.stages and lacking:
            raise BadInput(
                f"--stages: {stage} needs the profiles stage's results for "
                f"{', '.join(f'{k:g}' for k in lacking)} NF in {args.out}; add profiles to --stages"
            )


def same_subject(a: dict, b: dict) -> bool:
    """Whether two `summary.json` subject records describe the same subject and device. Where
    the file was read from is not part of it: the same file named by another path (relative,
    or a moved or copied folder) is the same subject, and an earlier run's results apply."""
    return {k: v for k, v in a.items() if k != "source"} == {
        k: v for k, v in b.items() if k != "source"
    }


def prepare_out(out):
    out = Path(out)
    try:
        (out / "figures").mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise BadInput(f"--out: cannot write to {out}: {e.strerror or e}")
    return out


def progress(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def main(argv=None):
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        out = prepare_out(args.out)
        # Before JAX runs anything: XLA reads its flags and the CPU's device count once.
        import jaxswing
        from jaxswing import runtime

        jaxswing.enable_fast_compile()
        runtime.cpu_devices_per_core(args.cpu_devices)
        from jaxswing.models import SubjectError, load_subject
        from jaxswing.problems import COSTS

        try:
            subject = load_subject(args.subject)
        except SubjectError as e:
            raise BadInput(f"--subject: {e}")

        costs = COSTS if args.costs is None else [c.strip() for c in args.costs.split(",")]
        for c in costs:
            if c not in COSTS:
                raise BadInput(f"--costs: unknown cost {c!r}; choose from {', '.join(COSTS)}")
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    import jax

    jax.config.update("jax_enable_x64", True)
    # Compiled and traced programs kept between runs: a second run skips most of the JIT wait.
    jaxswing.enable_compilation_cache()
    from jaxswing import pipeline

    # The muscle and profile stages' big solver programs compile ahead while the stages
    # before them run (jaxswing.runtime.precompile).
    if "muscle" in args.stages:
        from jaxswing.problems import _eq3

        _eq3.precompile()
    if "profiles" in args.stages:
        from jaxswing.profiles import _reoptimise

        _reoptimise.precompile()

    summary_path = out / "summary.json"
    summary = {}
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text())
        except ValueError:
            summary = {}
    head = pipeline.header(args.freqs, args.smoke, subject)
    earlier = summary.get("config", {}).get("subject")
    if earlier is not None and not same_subject(earlier, head["config"]["subject"]):
        summary = {}  # another subject: nothing of an earlier run applies
    try:
        check_prerequisites(args, summary)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    summary.update(head)
    summary["created"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    timing = summary.get("timing", {})
    t_all = time.perf_counter()
    for stage in args.stages:
        t0 = time.perf_counter()
        progress(f"stage {stage}: start")
        if stage == "pendulum":
            summary["pendulum"] = pipeline.pendulum_stage(
                args.freqs, costs, out, args.smoke, progress, subject
            )
        elif stage == "muscle":
            calibration, discrete = pipeline.muscle_stage(
                args.freqs, out, args.smoke, progress, subject
            )
            summary["calibration"], summary["muscle_discrete"] = calibration, discrete
        elif stage == "profiles":
            summary["profiles"] = pipeline.profiles_stage(
                args.freqs, out, args.smoke, progress, summary, subject
            )
            pipeline.write_report(summary, out)
        elif stage == "trials":
            summary["trials"], summary["fidelity"] = pipeline.trials_stage(
                args.freqs, out, args.smoke, progress, summary, subject
            )
        elif stage == "robust":
            summary["robust"] = pipeline.robust_stage(
                args.freqs,
                out,
                args.smoke,
                progress,
                summary,
                subject,
                objective=args.robust_objective,
                spread_scale=args.spread_scale,
            )
        timing[stage] = round(time.perf_counter() - t0, 3)
        progress(f"stage {stage}: done in {timing[stage]:.1f} s")
        summary["timing"] = timing
        _write_json(summary_path, summary)
    pipeline.wait_for_figures()  # the stages' figures, drawn in a thread while the next stage ran
    timing["total"] = round(time.perf_counter() - t_all, 3)
    summary["timing"] = timing
    _write_json(summary_path, summary)
    progress(f"wrote {summary_path} and {out / 'figures'}")
    return 0


def _write_json(path, obj):
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
