"""A configurable subject and device: the body the leg model is built from and the exoskeleton
it wears, read from a TOML file (`sweeps/freq_weight.py --subject FILE.toml`).

The paper's subject is the default file, shipped as `jaxswing/models/subjects/paper.toml`; it
reproduces the defaults of `_params.py` exactly (point mass, 80 kg, L = 0.365 m).

```toml
[body]
mass_kg = 80.0                # the leg is 0.161 of it (Winter 2009, Table 4.1)
com_length_m = 0.365          # hip to the leg's centre of mass; or leg_length_m, or height_m
segment_model = "point-mass"  # eq. 2; or "winter" (radius of gyration 0.560 of leg length)
muscle_strength_scale = 1.0   # multiplies F_max of RF and BF

[device]
added_inertia_kg_m2 = 0.0     # reflected inertia of the worn device about the hip
viscous_nms_rad = 0.0         # viscous friction of the unpowered device
coulomb_nm = 0.0              # Coulomb friction of the unpowered device
motor_config = "ak70_10.json" # the bridge's motor config: torque limits and rate cap
```

Exactly one of `com_length_m`, `leg_length_m` (greater trochanter to medial malleolus) and
`height_m` gives the leg's size: the centre of mass sits at 0.447 of the leg's length and the leg
is 0.491 of body height (Winter 2009, Table 4.1 and Fig. 4.1). Every field is optional (the
paper's value is the default); unknown keys and values outside the ranges of `BOUNDS` are
refused with a [`SubjectError`][] naming the field.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

from hardware_bridge.errors import BadInputError
from hardware_bridge.motor_config import load_motor_config

from ._muscle import BICEPS_FEMORIS, RECTUS_FEMORIS
from ._params import (
    LEG_LENGTH_M,
    LEG_MASS_FRACTION,
    SEGMENT_MODELS,
    SUBJECT_MASS_KG,
    WINTER_LEG_COM_FRACTION,
    WINTER_LEG_LENGTH_PER_HEIGHT,
    LegParams,
    segment_gyration_ratio,
)

DEFAULT_SUBJECT_FILE = Path(__file__).with_name("subjects") / "paper.toml"

BOUNDS = {
    # Adults, broadly: outside these the anthropometric fractions are not meant to hold.
    "mass_kg": (30.0, 200.0),
    "com_length_m": (0.2, 0.6),
    "leg_length_m": (0.5, 1.3),
    "height_m": (1.2, 2.3),
    "muscle_strength_scale": (0.2, 3.0),
    "added_inertia_kg_m2": (0.0, 1.0),
    "viscous_nms_rad": (0.0, 20.0),
    "coulomb_nm": (0.0, 10.0),
}
"""Accepted ranges of the numeric fields (inclusive)."""


class SubjectError(ValueError):
    """A subject file that cannot be used: the message is one line naming the file and field."""


@dataclasses.dataclass(frozen=True)
class Device:
    """The worn exoskeleton as the leg feels it.

    - `added_inertia_kg_m2`: inertia the device adds about the hip (its mass is taken on the
      hip axis: no gravity torque).
    - `viscous_nms_rad`, `coulomb_nm`: friction of the unpowered device (torque against ω:
      −b·ω − c·sign ω, smoothed in the trial's model).
    - `motor_config`: the bridge's motor config (name in `hardware_bridge/` or path); the
      torque limit and rate limit are read from it, never restated here.
    """

    added_inertia_kg_m2: float = 0.0
    viscous_nms_rad: float = 0.0
    coulomb_nm: float = 0.0
    motor_config: str = "ak70_10.json"

    def motor(self):
        """The bridge's `MotorConfig`."""
        return load_motor_config(self.motor_config)

    @property
    def max_torque_nm(self) -> float:
        """The largest torque the bridge may command with this motor (`torque_cap_nm`: the
        codec range or the config's peak-torque cap, 24.8 N·m for the AK70-10)."""
        return float(self.motor().torque_cap_nm)

    @property
    def max_torque_rate_nm_s(self) -> float:
        """The bridge's torque rate cap for this motor."""
        return float(self.motor().caps.torque_rate_nm_s)


@dataclasses.dataclass(frozen=True)
class Subject:
    """A subject's body and the device worn (module docstring).

    - `mass_kg`: body mass; the leg is `LEG_MASS_FRACTION` (0.161) of it.
    - `com_length_m`: hip to the leg's centre of mass (eq. 2's L).
    - `segment_model`: `"point-mass"` or `"winter"` (`_params.SEGMENT_MODELS`).
    - `muscle_strength_scale`: factor on F_max of both muscles.
    - `device`: the [`Device`][].
    - `source`: where it was read from (for the summary).
    """

    mass_kg: float = SUBJECT_MASS_KG
    com_length_m: float = LEG_LENGTH_M
    segment_model: str = "point-mass"
    muscle_strength_scale: float = 1.0
    device: Device = Device()
    source: str = "defaults"

    def leg_params(self) -> LegParams:
        """The pendulum of this subject ([`LegParams`][])."""
        return LegParams(
            length_m=self.com_length_m,
            mass_kg=LEG_MASS_FRACTION * self.mass_kg,
            gyration_ratio=segment_gyration_ratio(self.segment_model),
        )

    def muscles(self):
        """(RF, BF) `MuscleParams` with F_max scaled by `muscle_strength_scale`."""
        s = self.muscle_strength_scale
        return tuple(
            m if s == 1.0 else dataclasses.replace(m, f_max_n=m.f_max_n * s)
            for m in (RECTUS_FEMORIS, BICEPS_FEMORIS)
        )

    def muscle_leg(self, freq_factor: float = 1.0, **controller_fields):
        """The muscle leg of this subject swinging at `freq_factor` of NF (uncalibrated)."""
        from ._leg import muscle_leg

        rf, bf = self.muscles()
        model = muscle_leg(freq_factor, leg=self.leg_params(), **controller_fields)
        return dataclasses.replace(model, rf=rf, bf=bf)

    def describe(self) -> dict:
        """Plain fields for `summary.json`."""
        out = dataclasses.asdict(self)
        out["leg_inertia_kg_m2"] = float(self.leg_params().inertia_kg_m2)
        out["motor_max_torque_nm"] = self.device.max_torque_nm
        return out


_BODY = {"mass_kg", "com_length_m", "leg_length_m", "height_m", "segment_model",
         "muscle_strength_scale"}  # fmt: skip
_DEVICE = {"added_inertia_kg_m2", "viscous_nms_rad", "coulomb_nm", "motor_config"}


def _number(table, key, where):
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SubjectError(f"{where}: {key} must be a number, got {value!r}")
    value = float(value)
    lo, hi = BOUNDS[key]
    if not (math.isfinite(value) and lo <= value <= hi):
        raise SubjectError(f"{where}: {key} = {value:g} is outside [{lo:g}, {hi:g}]")
    return value


def subject_from_dict(doc: dict, source: str = "subject") -> Subject:
    """A [`Subject`][] from a parsed TOML document; raises [`SubjectError`][] (one line)."""
    unknown = set(doc) - {"body", "device"}
    if unknown:
        raise SubjectError(f"{source}: unknown table(s) {sorted(unknown)}; use [body], [device]")
    body, device = doc.get("body", {}), doc.get("device", {})
    for name, table, allowed in (("body", body, _BODY), ("device", device, _DEVICE)):
        if not isinstance(table, dict):
            raise SubjectError(f"{source}: [{name}] must be a table")
        extra = set(table) - allowed
        if extra:
            raise SubjectError(f"{source}: unknown key(s) {sorted(extra)} in [{name}]")
    sizes = [k for k in ("com_length_m", "leg_length_m", "height_m") if k in body]
    if len(sizes) > 1:
        raise SubjectError(
            f"{source}: give one of com_length_m, leg_length_m, height_m, not {sizes}"
        )
    where = f"{source} [body]"
    fields = {}
    if "mass_kg" in body:
        fields["mass_kg"] = _number(body, "mass_kg", where)
    if sizes == ["com_length_m"]:
        fields["com_length_m"] = _number(body, "com_length_m", where)
    elif sizes == ["leg_length_m"]:
        fields["com_length_m"] = WINTER_LEG_COM_FRACTION * _number(body, "leg_length_m", where)
    elif sizes == ["height_m"]:
        leg = WINTER_LEG_LENGTH_PER_HEIGHT * _number(body, "height_m", where)
        fields["com_length_m"] = WINTER_LEG_COM_FRACTION * leg
    if "segment_model" in body:
        model = body["segment_model"]
        if model not in SEGMENT_MODELS:
            raise SubjectError(
                f"{where}: segment_model must be one of {', '.join(SEGMENT_MODELS)}, got {model!r}"
            )
        fields["segment_model"] = model
    if "muscle_strength_scale" in body:
        fields["muscle_strength_scale"] = _number(body, "muscle_strength_scale", where)
    where = f"{source} [device]"
    dev = {k: _number(device, k, where) for k in _DEVICE - {"motor_config"} if k in device}
    if "motor_config" in device:
        name = device["motor_config"]
        if not isinstance(name, str):
            raise SubjectError(f"{where}: motor_config must be a string, got {name!r}")
        try:
            load_motor_config(name)
        except (BadInputError, OSError, ValueError) as exc:
            detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise SubjectError(f"{where}: motor_config {name!r}: {detail}") from None
        dev["motor_config"] = name
    return Subject(**fields, device=Device(**dev), source=source)


def load_subject(path: str | Path | None = None) -> Subject:
    """Read a subject file (default: the paper's subject, `DEFAULT_SUBJECT_FILE`).

    **Raises:** [`SubjectError`][] with a one-line message for a missing, unreadable or
    malformed file, an unknown key, or a value out of range.
    """
    path = DEFAULT_SUBJECT_FILE if path is None else Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SubjectError(
            f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}"
        ) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SubjectError(f"{path}: not valid TOML: {exc}") from None
    return subject_from_dict(doc, str(path))
