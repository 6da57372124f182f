"""Profile JSON (schema `jaxswing.profile/1`): validation and the numpy evaluator.

The profile file is the one contract between simulation and hardware. The JSON Schema
(`profile.schema.json`, next to this file) fixes the shape; `validate_profile` adds the rules a
schema cannot express. `evaluate_profile` is the torque the bridge plays in FORWARD; jaxswing's JAX
evaluator implements the same formulas and must agree to 1e-9 N·m.

Families (angles θ in degrees, first clipped to the swing [start, end], default [−20, +30]):

- `rms`: params P1, P2, P3 (N·m), L (deg); piecewise-linear through (start, P1), (L, P2),
  (end, P3); start < L < end.
- `pkk`: params V1, V2 (N·m), S, W (deg, W > 0);
  τ = V1 + (V2 − V1)·0.5·(1 + tanh((θ − S)/W)); start < S < end.
- `dismm`: params D1..D4 (N·m), C1, C2 (deg); piecewise-linear through (start, D1), (C1, D2),
  (C2, D3), (end, D4); start < C1 < C2 < end.

`positive_work: true` requires every torque parameter ≥ 0 (on the forward swing ω > 0, so τ·ω ≥ 0
is τ ≥ 0). Every |torque parameter| must be ≤ `limits.max_torque_nm` and ≤ the motor's range;
since both piecewise-linear interpolation and the smooth step stay between their anchors, the
whole curve then stays within the limits.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import types
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hardware_bridge.errors import BadInputError
from hardware_bridge.jsonfile import find_non_finite, read_json, validate_against

SCHEMA_ID = "jaxswing.profile/1"
SCHEMA_PATH = Path(__file__).with_name("profile.schema.json")
EXAMPLES_DIR = Path(__file__).with_name("examples")
DEFAULT_SWING_DEG = (-20.0, 30.0)

# family -> (torque parameter names in anchor order, location parameter names in order)
FAMILY_PARAMS = {
    "rms": (("P1", "P2", "P3"), ("L",)),
    "pkk": (("V1", "V2"), ("S",)),
    "dismm": (("D1", "D2", "D3", "D4"), ("C1", "C2")),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Profile:
    """A validated profile. `doc` is the parsed JSON as read; the other fields are views of it."""

    name: str
    family: str
    positive_work: bool
    frequency_factor: float
    frequency_hz: float
    params: Mapping  # read-only
    swing_start_deg: float
    swing_end_deg: float
    max_torque_nm: float
    angle_min_deg: float
    angle_max_deg: float
    provenance: Mapping
    doc: Mapping
    # anchors of the piecewise-linear families, precomputed for the control loop
    _xp: np.ndarray | None = None
    _fp: np.ndarray | None = None


@functools.cache
def load_schema() -> dict:
    """The profile JSON Schema shipped with the package (`SCHEMA_PATH`)."""
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


def swing_of(doc: Mapping) -> tuple[float, float]:
    """(start, end) of the forward swing in degrees: `swing_deg` or the default (−20, +30)."""
    swing = doc.get("swing_deg")
    if swing is None:
        return DEFAULT_SWING_DEG
    return float(swing["start"]), float(swing["end"])


def _anchors(family: str, params: Mapping, start: float, end: float):
    """(xp, fp) of a piecewise-linear family, None for pkk."""
    if family == "rms":
        return (
            np.array([start, params["L"], end], dtype=float),
            np.array([params["P1"], params["P2"], params["P3"]], dtype=float),
        )
    if family == "dismm":
        return (
            np.array([start, params["C1"], params["C2"], end], dtype=float),
            np.array([params["D1"], params["D2"], params["D3"], params["D4"]], dtype=float),
        )
    return None, None


def evaluate_profile(profile: Profile | Mapping, angle_deg):
    """Torque (N·m) the profile asks for at hip angle `angle_deg` (deg), vectorised.

    **Arguments:**

    - `profile`: a `Profile` from `validate_profile`/`load_profile`, or a parsed profile document
      (a dict; not validated here).
    - `angle_deg`: scalar or array of hip angles in degrees.

    **Returns:** an array of the same shape (a numpy scalar for a scalar input). This is the
    profile itself, before the bridge's torque clamp and outside any state machine.
    """
    if isinstance(profile, Profile):
        family, params = profile.family, profile.params
        start, end = profile.swing_start_deg, profile.swing_end_deg
        xp, fp = profile._xp, profile._fp
    else:
        family, params = profile["family"], profile["params"]
        start, end = swing_of(profile)
        xp, fp = _anchors(family, params, start, end)
    theta = np.clip(np.asarray(angle_deg, dtype=float), start, end)
    if family == "pkk":
        v1, v2 = float(params["V1"]), float(params["V2"])
        s, w = float(params["S"]), float(params["W"])
        return v1 + (v2 - v1) * 0.5 * (1.0 + np.tanh((theta - s) / w))
    if family in ("rms", "dismm"):
        return np.interp(theta, xp, fp)
    raise ValueError(f"unknown profile family {family!r}")


def validate_profile(
    doc, motor_max_torque_nm: float | None = None, source: str | None = None
) -> Profile:
    """Check a parsed profile document against the schema and the semantic rules.

    **Arguments:**

    - `doc`: the parsed JSON.
    - `motor_max_torque_nm`: the motor's torque range (symmetric magnitude); torque parameters
      beyond it are refused. None skips that check.
    - `source`: file name used in error messages.

    **Returns:** a `Profile`. **Raises:** `BadInputError` naming the first offending field.
    """
    try:
        return _validate(doc, motor_max_torque_nm)
    except BadInputError as exc:
        raise (exc.with_source(source) if source else exc) from None


def load_profile(path: str | Path, motor_max_torque_nm: float | None = None) -> Profile:
    """Read and validate a profile file; raise `BadInputError` (one line, names the field)."""
    return validate_profile(read_json(path), motor_max_torque_nm, source=str(path))


def _validate(doc, motor_max_torque_nm) -> Profile:
    if not isinstance(doc, dict):
        raise BadInputError("(top level)", "a profile must be a JSON object")
    bad = find_non_finite(doc)
    if bad is not None:
        raise BadInputError(bad[0], f"non-finite number {bad[1]!r} (NaN/Infinity not allowed)")
    # The two mistakes most worth a precise message, before the generic schema errors.
    if "schema" in doc and doc["schema"] != SCHEMA_ID:
        raise BadInputError(
            "schema",
            f"unsupported schema version {doc['schema']!r} (this bridge reads {SCHEMA_ID!r})",
        )
    if "family" in doc and doc["family"] not in FAMILY_PARAMS:
        raise BadInputError(
            "family",
            f"unknown family {doc['family']!r} (expected one of {', '.join(FAMILY_PARAMS)})",
        )
    validate_against(load_schema(), doc)

    family = doc["family"]
    params = doc["params"]
    limits = doc["limits"]
    start, end = swing_of(doc)
    torque_names, location_names = FAMILY_PARAMS[family]

    if not start < end:
        raise BadInputError("swing_deg.end", f"swing end {end} must be greater than start {start}")
    if not limits["angle_min_deg"] < limits["angle_max_deg"]:
        raise BadInputError(
            "limits.angle_max_deg",
            f"{limits['angle_max_deg']} must be greater than limits.angle_min_deg "
            f"{limits['angle_min_deg']}",
        )
    if limits["angle_min_deg"] > start:
        raise BadInputError(
            "limits.angle_min_deg",
            f"{limits['angle_min_deg']} is above the swing "
            f"start {start}: the angle window must contain the whole swing",
        )
    if limits["angle_max_deg"] < end:
        raise BadInputError(
            "limits.angle_max_deg",
            f"{limits['angle_max_deg']} is below the swing "
            f"end {end}: the angle window must contain the whole swing",
        )

    # Locations strictly increasing and strictly inside the swing.
    previous_name, previous = "swing start", start
    for name in location_names:
        value = params[name]
        if not value > previous:
            where = "outside the swing" if previous_name == "swing start" else "out of order"
            raise BadInputError(
                f"params.{name}",
                f"location {value} deg is {where}: it must be "
                f"greater than {previous_name} ({previous})",
            )
        previous_name, previous = f"params.{name}", value
    if not previous < end:
        raise BadInputError(
            f"params.{location_names[-1]}",
            f"location {previous} deg is outside "
            f"the swing: it must be less than the swing end ({end})",
        )

    for name in torque_names:
        value = params[name]
        if abs(value) > limits["max_torque_nm"]:
            raise BadInputError(
                f"params.{name}",
                f"|torque| {abs(value)} N*m exceeds "
                f"limits.max_torque_nm ({limits['max_torque_nm']})",
            )
        if motor_max_torque_nm is not None and abs(value) > motor_max_torque_nm:
            raise BadInputError(
                f"params.{name}",
                f"|torque| {abs(value)} N*m exceeds the motor's "
                f"torque limit (±{motor_max_torque_nm:g} N*m: its range or peak-torque cap)",
            )
        if doc["positive_work"] and value < 0:
            raise BadInputError(
                f"params.{name}",
                f"negative torque {value} N*m in a positive_work "
                "profile (positive work needs torque >= 0 on the forward swing)",
            )

    xp, fp = _anchors(family, params, start, end)
    return Profile(
        name=doc["name"],
        family=family,
        positive_work=bool(doc["positive_work"]),
        frequency_factor=float(doc["frequency_factor"]),
        frequency_hz=float(doc["frequency_hz"]),
        params=types.MappingProxyType({k: float(v) for k, v in params.items()}),
        swing_start_deg=start,
        swing_end_deg=end,
        max_torque_nm=float(limits["max_torque_nm"]),
        angle_min_deg=float(limits["angle_min_deg"]),
        angle_max_deg=float(limits["angle_max_deg"]),
        provenance=types.MappingProxyType(dict(doc["provenance"])),
        doc=types.MappingProxyType(doc),
        _xp=xp,
        _fp=fp,
    )


def curve(
    profile: Profile,
    clamp_nm: float,
    step_deg: float = 0.5,
    start_deg: float = -20.0,
    end_deg: float = 30.0,
):
    """(angles, torques) the bridge commands in FORWARD on a grid, after the torque clamp.

    The grid is built from integers so that every angle is exact (−20.0, −19.5, …, 30.0).
    """
    n = round((end_deg - start_deg) / step_deg)
    angles = start_deg + step_deg * np.arange(n + 1)
    torques = np.clip(evaluate_profile(profile, angles), -clamp_nm, clamp_nm)
    return angles, torques
