"""Profile JSON export (schema `jaxswing.profile/1`, `hardware_bridge/profile.schema.json`)
and its JAX evaluation.

The schema and the semantic rules live in `hardware_bridge.profile` (the side that must refuse
bad files); this module builds documents, checks every one with the bridge's own
`validate_profile` before it touches the disk, and evaluates documents with the JAX family
functions, which agree with the bridge's numpy `evaluate_profile` to round-off.

File names are `<NAME>_<pct>.json`, NAME in `PROFILE_NAMES` (RMS, PKK, DISMM and their -PW
twins) and pct = round(100·k) of the frequency factor k, e.g. `DISMM-PW_80.json`.
"""

from __future__ import annotations

import datetime
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hardware_bridge.errors import BadInputError
from hardware_bridge.profile import SCHEMA_ID, Profile, swing_of, validate_profile

from .._version import __version__
from ._families import (
    FAMILIES,
    MOTOR_MAX_TORQUE_NM,
    TORQUE_NAMES,
    family_torque,
    params_from_dict,
    params_to_dict,
)

PROFILE_NAMES = ("RMS", "PKK", "DISMM", "RMS-PW", "PKK-PW", "DISMM-PW")
DEFAULT_ANGLE_MIN_DEG = -25.0
DEFAULT_ANGLE_MAX_DEG = 35.0
# The bridge clamps at limits.max_torque_nm: a margin above the profile's own peak, so the clamp
# never reshapes the profile, but no more than the motor can give and at least a few N·m, so a
# near-zero profile does not trip on ordinary noise in the commanded torque.
TORQUE_LIMIT_MARGIN = 1.25
MIN_TORQUE_LIMIT_NM = 5.0


def profile_name(family: str, positive_work: bool) -> str:
    """The paper's profile name: `"RMS"`, `"PKK-PW"`, … ."""
    if family not in FAMILIES:
        raise ValueError(f"unknown profile family {family!r}; choose from {', '.join(FAMILIES)}")
    return family.upper() + ("-PW" if positive_work else "")


def profile_filename(name: str, freq_factor: float) -> str:
    """`<NAME>_<pct>.json` with pct = round(100·freq_factor), e.g. `RMS-PW_110.json`."""
    return f"{name}_{round(100 * float(freq_factor))}.json"


def default_limits(
    family: str, params: Mapping, motor_max_torque_nm: float = MOTOR_MAX_TORQUE_NM
) -> dict:
    """Default `limits`: max_torque_nm = min(motor, max(5, 1.25·max|torque param|)), angle
    window [−25°, +35°] (5° beyond each end of the swing, inside the rig's range)."""
    peak = max(abs(float(params[n])) for n in TORQUE_NAMES[family])
    return {
        "max_torque_nm": min(
            motor_max_torque_nm, max(MIN_TORQUE_LIMIT_NM, TORQUE_LIMIT_MARGIN * peak)
        ),
        "angle_min_deg": DEFAULT_ANGLE_MIN_DEG,
        "angle_max_deg": DEFAULT_ANGLE_MAX_DEG,
    }


def _plain(value):
    """numpy/jax scalars and arrays → Python floats, ints, lists (JSON-serialisable)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, str) or value is None:
        return value
    arr = np.asarray(value)
    if arr.ndim == 0:
        return float(arr)
    return [_plain(v) for v in arr.tolist()]


def utc_now_iso() -> str:
    """Current UTC time as ISO 8601 with a `Z`, to the second."""
    now = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
    return now.isoformat().replace("+00:00", "Z")


def profile_document(
    name: str | None,
    family: str,
    positive_work: bool,
    freq_factor: float,
    freq_hz: float,
    params: Mapping,
    limits: Mapping | None = None,
    provenance: Mapping | None = None,
    swing_deg: tuple[float, float] = (-20.0, 30.0),
) -> dict:
    """A profile document (a dict ready for `json.dump`) that validates against
    `hardware_bridge/profile.schema.json`.

    **Arguments:**

    - `name`: one of `PROFILE_NAMES` (must then match `family` and `positive_work`), another
      label, or None for `profile_name(family, positive_work)`.
    - `family`, `positive_work`: the family and whether this is its -PW twin.
    - `freq_factor`, `freq_hz`: the swing frequency as a fraction of NF and in Hz.
    - `params`: the family's parameters by JSON name (N·m, deg), e.g. `FitResult.params`; a
      missing PKK `W` takes the default width, numpy/jax scalars are converted.
    - `limits`: `max_torque_nm`, `angle_min_deg`, `angle_max_deg`; missing keys (or None)
      take [`default_limits`][].
    - `provenance`: must name `model` and `cost`; `w` and `pr_sim` are null unless given;
      `created` (UTC, ISO 8601) and `version` (jaxswing's) are filled in unless given. Extra
      keys are kept.
    - `swing_deg`: (start, end) of the swing, written as `swing_deg`.

    **Returns:** the document. It is not validated here: [`write_profile`][] does that.
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown profile family {family!r}; choose from {', '.join(FAMILIES)}")
    positive_work = bool(positive_work)
    expected = profile_name(family, positive_work)
    if name is None:
        name = expected
    elif name in PROFILE_NAMES and name != expected:
        raise ValueError(
            f"profile name {name!r} does not match family={family!r}, "
            f"positive_work={positive_work} (that is {expected!r})"
        )
    params = params_to_dict(family, params_from_dict(family, params))
    limits = {**default_limits(family, params), **_plain(dict(limits or {}))}
    provenance = dict(provenance or {})
    missing = [k for k in ("model", "cost") if k not in provenance]
    if missing:
        raise ValueError(f"provenance must name {missing} (e.g. model='pendulum', cost='rms')")
    provenance = {
        "model": provenance.pop("model"),
        "cost": provenance.pop("cost"),
        "w": provenance.pop("w", None),
        "pr_sim": provenance.pop("pr_sim", None),
        "created": provenance.pop("created", None) or utc_now_iso(),
        "version": provenance.pop("version", None) or __version__,
        **provenance,
    }
    return {
        "schema": SCHEMA_ID,
        "name": name,
        "family": family,
        "positive_work": positive_work,
        "frequency_factor": float(freq_factor),
        "frequency_hz": float(freq_hz),
        "params": params,
        "angle_unit": "deg",
        "torque_unit": "N*m",
        "swing_deg": {"start": float(swing_deg[0]), "end": float(swing_deg[1])},
        "limits": limits,
        "provenance": _plain(provenance),
    }


def write_profile(
    path: str | Path, doc: Mapping, motor_max_torque_nm: float = MOTOR_MAX_TORQUE_NM
) -> Path:
    """Validate a profile document with the bridge's validator, then write it.

    What is validated is the serialised text parsed back, i.e. exactly what the bridge will
    read. The file is written to a temporary name and renamed, so a reader never sees half a
    profile and an invalid document leaves no file behind.

    **Arguments:**

    - `path`: the file to write (parent folders are created).
    - `doc`: a profile document, e.g. from [`profile_document`][].
    - `motor_max_torque_nm`: torque parameters beyond the motor's range are refused too.

    **Returns:** the path written. **Raises:** `BadInputError` (a `ValueError`) naming the
    offending field, with nothing written.
    """
    path = Path(path)
    try:
        text = json.dumps(_plain(doc), indent=2, allow_nan=False) + "\n"
    except ValueError as exc:  # NaN or infinity somewhere
        raise BadInputError(
            "(document)", f"refusing to write: {exc} (NaN/Infinity not allowed)", str(path)
        ) from None
    try:
        validate_profile(json.loads(text), motor_max_torque_nm)
    except BadInputError as exc:
        raise BadInputError(
            exc.field, f"{exc.message} (refusing to write an invalid profile)", str(path)
        ) from None
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def export_profile(directory: str | Path, doc: Mapping, **kwargs) -> Path:
    """[`write_profile`][] to `directory/<NAME>_<pct>.json` ([`profile_filename`][])."""
    path = Path(directory) / profile_filename(doc["name"], doc["frequency_factor"])
    return write_profile(path, doc, **kwargs)


def jax_evaluate(profile: Profile | Mapping, angle_deg):
    """Torque (N·m) of a profile document at `angle_deg` (deg), with the JAX family function.

    **Arguments:**

    - `profile`: a parsed profile document (dict) or a bridge `Profile`.
    - `angle_deg`: scalar or array of angles in degrees.

    **Returns:** a jax array of torques, the same function as the bridge's `evaluate_profile`
    (clipped to the swing; agreement to ~1e-15 N·m).
    """
    doc = profile.doc if isinstance(profile, Profile) else profile
    family = doc["family"]
    params = params_from_dict(family, doc["params"])
    return family_torque(family, params, angle_deg, swing_of(doc))
