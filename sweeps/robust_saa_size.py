"""How far the robust stage's two solvers disagree because of the SAA set's size.

    python sweeps/robust_saa_size.py [--out results] [--subjects 128] [--sampling sobol]
                                     [--cells RMS:1.1,...] [--stage-set] [--start adam]

Re-solves the sample-average problem of the chosen cells of a finished robust stage
(`--out`'s summary.json) on a larger fixed set of subjects (its own seed, the stage's
distribution, drawn by `--sampling`), judges it on the stage's held-out subjects, and prints
the gap to Adam's exported design in expected PR (pp) and in the held-out mean of the design
loss, beside the stage's gap at its own SAA size. Default cells: those the stage reports as
not agreeing. `--stage-set` re-solves on the stage's own SAA set instead (its seed, size and
sampling), `--start adam` starts the solve at Adam's design instead of the nominal one; both
designs' mean L on the set and their swing-row margins (mean end angle − (mean θT − margin))
on the set and on the held-out subjects are printed too.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results")
    p.add_argument("--subjects", type=int, default=128)
    p.add_argument("--sampling", choices=("random", "sobol"), default="sobol")
    p.add_argument("--cells", default=None, help="NAME:k comma list (default: not agreeing)")
    p.add_argument("--stage-set", action="store_true", help="the stage's own SAA set")
    p.add_argument("--start", choices=("nominal", "adam"), default="nominal")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    path = Path(args.out) / "summary.json"
    if not path.is_file():
        print(f"error: {path} not found: run the robust stage into --out first", file=sys.stderr)
        return 2
    summary = json.loads(path.read_text())
    entries = summary.get("robust")
    if not entries:
        print(f"error: no robust stage results in {args.out}/summary.json", file=sys.stderr)
        return 2

    import dataclasses

    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from jaxswing.problems import DEFAULT_W, calibrate
    from jaxswing.profiles import (
        HELD_OUT_SEED,
        SAA_SEED,
        RobustOptions,
        design_populations,
        params_from_dict,
        population_rms_bio_torque,
        population_terms,
        saa_reoptimise,
    )

    if args.cells:
        wanted = {(n, float(k)) for n, k in (c.split(":") for c in args.cells.split(","))}
        cells = [e for e in entries if (e["name"], e["freq_factor"]) in wanted]
    else:
        cells = [e for e in entries if not e["converged"]]
    freqs = sorted({e["freq_factor"] for e in summary["robust"]})
    nominal = {(e["name"], e["freq_factor"]): e for e in summary["profiles"]}
    robust = {(e["name"], e["freq_factor"]): e for e in summary["robust"]}
    e0 = cells[0]
    options = dataclasses.replace(
        RobustOptions(), objective=e0["objective"], spread_scale=e0["spread_scale"]
    )
    if args.stage_set:
        set_seed = SAA_SEED
    else:
        set_seed = 26_500
        options = dataclasses.replace(
            options, saa_subjects=args.subjects, saa_sampling=args.sampling
        )
    models, _ = calibrate(freqs)
    models = [jax.tree.map(lambda x, i=i: x[i], models) for i in range(len(freqs))]
    here = sorted({freqs.index(e["freq_factor"]) for e in cells})
    # The stage's held-out subjects (same seed, same size), and a new, larger SAA set.
    requests = []
    for i in here:
        requests += [
            (models[i], freqs[i], options.saa_subjects, set_seed + i, options.saa_sampling),
            (models[i], freqs[i], e0["n_held_out"], HELD_OUT_SEED + i),
        ]
    pops = design_populations(requests, options.spread_scale)
    drawn = {i: (pops[2 * j], pops[2 * j + 1]) for j, i in enumerate(here)}
    t0 = time.perf_counter()
    fams = [e["family"] for e in cells]
    start_of = nominal if args.start == "nominal" else robust
    starts = [
        np.asarray(params_from_dict(e["family"], start_of[(e["name"], e["freq_factor"])]["params"]))
        for e in cells
    ]
    sets = [drawn[freqs.index(e["freq_factor"])][0] for e in cells]
    pws = [e["positive_work"] for e in cells]
    saa = saa_reoptimise(sets, fams, starts, pws, DEFAULT_W, options)
    print(f"SAA on {options.saa_subjects} subjects: {time.perf_counter() - t0:.0f} s")

    print(
        "cell | stage gap (pp) | gap here (pp) | L Adam − L SAA held out (%) | SAA converged"
        " | set L Adam, SAA | swing margin Adam, SAA: set, held out (deg)"
    )
    for e, r in zip(cells, saa):
        saa_set, held = drawn[freqs.index(e["freq_factor"])]
        f = e["family"]
        adam = np.asarray(params_from_dict(f, e["params"]))
        set_loss, set_margin = population_terms(
            *saa_set, [f, f], [adam, r["params_vec"]], DEFAULT_W
        )
        loss, held_margin = population_terms(*held, [f, f], [adam, r["params_vec"]], DEFAULT_W)
        margins = np.degrees(np.concatenate([set_margin, held_margin]))
        rms = np.asarray(
            population_rms_bio_torque(held[0], ["rms", f, f], [np.zeros(4), adam, r["params_vec"]])
        )
        pr = (rms[:, 1:] - rms[:, :1]) / rms[:, :1]
        gap = 100 * (pr[:, 0].mean() - pr[:, 1].mean())
        dl = 100 * (loss[0].mean() / loss[1].mean() - 1)
        print(
            f"{e['name']} {e['freq_factor']:g} | {e['optax_vs_saa_pp']:+.2f} | {gap:+.2f} "
            f"| {dl:+.3f} | {r['converged']} | {set_loss[0].mean():.6f}, {set_loss[1].mean():.6f}"
            f" | {margins[0]:+.4f}, {margins[1]:+.4f}; {margins[2]:+.4f}, {margins[3]:+.4f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
