"""Session plans (schema `hardware_bridge.plan/1`) and the order of a session's steps.

The paper's hardware study (§2.3.3) is one session per subject: the maximum voluntary
contraction (MVC) of each muscle, the baselines (free swinging without the exoskeleton, NE, and
swinging in it unpowered, ZA) at every frequency the profiles use, then every profile `repeats`
times, the subject swinging to a metronome. `plan_steps` turns a plan into that list of steps:

1. `mvc_rf`, `mvc_bf`: manual (EMG only, no bridge run);
2. `NE` at each frequency (if the plan lists it): manual, with the metronome;
3. `ZA` at each frequency (if listed): a bridge run with `--transparent` (zero torque, every
   check running), playing the first listed profile at that frequency for its timing;
4. the profile trials: `order: as-listed` runs repeat 1 of every profile in the plan's order,
   then repeat 2, and so on (so a profile's repeats are apart in time, as fatigue builds);
   `order: randomised` shuffles those trials with Python's `random.Random(seed)`, whose shuffle
   is the same for a seed on every platform and Python version since 3.2.

Trials (every step but the MVCs) are numbered from 1 in this order: `trial_03_RMS_80_rep1` is the
third trial, RMS at 80 % NF, repeat 1. A frequency is named by round(100 · frequency_factor).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import random
import re
from pathlib import Path

from hardware_bridge import profile as profile_mod
from hardware_bridge.errors import BadInputError
from hardware_bridge.jsonfile import read_json, validate_against

SCHEMA_ID = "hardware_bridge.plan/1"
SCHEMA_PATH = Path(__file__).with_name("plan.schema.json")
MANUAL_KINDS = ("mvc", "NE")
MUSCLES = ("rf", "bf")


@functools.cache
def load_schema() -> dict:
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


@dataclasses.dataclass(frozen=True)
class Plan:
    path: Path
    subject: str
    profile_files: tuple[Path, ...]  # resolved against the plan's folder
    profile_entries: tuple[str, ...]  # as written in the plan
    profiles: tuple[profile_mod.Profile, ...]
    repeats: int
    baselines: tuple[str, ...]
    trial_s: float
    rest_s: float
    order: str
    seed: int | None
    text: str


@dataclasses.dataclass(frozen=True)
class Step:
    """One step of a session. `kind`: `mvc`, `NE` (manual), `ZA` or `profile` (bridge runs)."""

    number: int  # 1-based position in the session
    name: str
    kind: str
    freq_factor: float | None = None
    frequency_hz: float | None = None
    profile_name: str | None = None
    profile_index: int | None = None  # into Plan.profiles (the one played, or timing the NE)
    repeat: int | None = None
    muscle: str | None = None

    @property
    def manual(self) -> bool:
        return self.kind in MANUAL_KINDS


def load_plan(path, motor_max_torque_nm: float | None = None) -> Plan:
    """Read a plan, validate it and every profile it names.

    **Raises:** `BadInputError`, one line naming the plan and the field (`profiles[1]`, `repeats`).
    """
    path = Path(path)
    doc = read_json(path)
    try:
        validate_against(load_schema(), doc)
    except BadInputError as exc:
        raise exc.with_source(str(path)) from None
    profiles, files = [], []
    seen = {}
    for i, entry in enumerate(doc["profiles"]):
        file = path.parent / entry
        if not file.is_file():
            raise BadInputError(
                f"profiles[{i}]",
                f"no such profile file {entry!r} (relative to the plan)",
                str(path),
            )
        try:
            prof = profile_mod.load_profile(file, motor_max_torque_nm)
        except BadInputError as exc:
            raise BadInputError(f"profiles[{i}]", str(exc), str(path)) from None
        cell = (prof.name, round(prof.frequency_factor, 6))
        if cell in seen:
            raise BadInputError(
                f"profiles[{i}]",
                f"{prof.name} at {prof.frequency_factor:g} x NF is already profiles[{seen[cell]}] "
                "(list a profile once; `repeats` repeats it)",
                str(path),
            )
        seen[cell] = i
        profiles.append(prof)
        files.append(file)
    return Plan(
        path=path,
        subject=doc["subject"],
        profile_files=tuple(files),
        profile_entries=tuple(doc["profiles"]),
        profiles=tuple(profiles),
        repeats=int(doc["repeats"]),
        baselines=tuple(doc["baselines"]),
        trial_s=float(doc["trial_s"]),
        rest_s=float(doc["rest_s"]),
        order=doc["order"],
        seed=doc.get("seed"),
        text=path.read_text(encoding="utf-8"),
    )


def percent_of(freq_factor: float) -> int:
    return round(100 * freq_factor)


def _slug(name: str) -> str:
    # Profile names end up in file names: keep them portable.
    return re.sub(r"[^A-Za-z0-9-]+", "-", name).strip("-") or "profile"


def plan_steps(plan: Plan) -> list[Step]:
    """Every step of the session, in the order it runs (module docstring)."""
    steps: list[Step] = [Step(0, f"mvc_{m}", "mvc", muscle=m) for m in MUSCLES]
    first_at: dict[float, int] = {}
    for i, prof in enumerate(plan.profiles):
        first_at.setdefault(round(prof.frequency_factor, 6), i)
    trials: list[Step] = []
    for kind in ("NE", "ZA"):
        if kind not in plan.baselines:
            continue
        for k, i in sorted(first_at.items()):
            trials.append(
                Step(0, f"{kind}_{percent_of(k)}", kind, k, plan.profiles[i].frequency_hz, None, i)
            )
    runs = [(repeat, i) for repeat in range(1, plan.repeats + 1) for i in range(len(plan.profiles))]
    if plan.order == "randomised":
        random.Random(plan.seed).shuffle(runs)
    for repeat, i in runs:
        prof = plan.profiles[i]
        k = round(prof.frequency_factor, 6)
        name = f"{_slug(prof.name)}_{percent_of(k)}_rep{repeat}"
        trials.append(Step(0, name, "profile", k, prof.frequency_hz, prof.name, i, repeat))
    numbered = [dataclasses.replace(s, number=n) for n, s in enumerate(steps, start=1)]
    for j, s in enumerate(trials, start=1):
        numbered.append(
            dataclasses.replace(s, number=len(steps) + j, name=f"trial_{j:02d}_{s.name}")
        )
    return numbered
