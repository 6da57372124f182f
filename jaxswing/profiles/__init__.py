"""The angle-based profile families (RMS, PKK, DISMM and their positive-work twins): their
torque curves, the fit to the discrete optima, the re-optimisation on the muscle leg, the
validation against the unassisted swing (eq. 4), and the export as `jaxswing.profile/1` JSON
that `hardware_bridge` plays.

Imports `jaxswing.models`, `jaxswing.nlp`, `jaxswing.problems`, `jaxswing.runtime` and
`hardware_bridge` (the profile schema and the motor's limits).
"""

from ._export import (
    PROFILE_NAMES,
    default_limits,
    export_profile,
    jax_evaluate,
    profile_document,
    profile_filename,
    profile_name,
    write_profile,
)
from ._families import (
    FAMILIES,
    FamilyBounds,
    family_torque,
    family_torque_rad,
    forward_swing_torque,
    params_from_dict,
    params_to_dict,
)
from ._fit import (
    FitOptions,
    FitResult,
    fit_family,
    fit_trajectories,
    fit_trajectory,
    trajectory_fit_data,
)
from ._reoptimise import SMOOTHING_DEG, reoptimise
from ._validate import (
    N_SUBJECTS,
    paired_significance,
    perturbed_subjects,
    population_rms_bio_torque,
    population_summary,
    recalibrated_subjects,
)

__all__ = [
    "FAMILIES",
    "N_SUBJECTS",
    "PROFILE_NAMES",
    "SMOOTHING_DEG",
    "FamilyBounds",
    "FitOptions",
    "FitResult",
    "default_limits",
    "export_profile",
    "family_torque",
    "family_torque_rad",
    "fit_family",
    "fit_trajectories",
    "fit_trajectory",
    "forward_swing_torque",
    "jax_evaluate",
    "paired_significance",
    "params_from_dict",
    "params_to_dict",
    "perturbed_subjects",
    "population_rms_bio_torque",
    "population_summary",
    "profile_document",
    "profile_filename",
    "profile_name",
    "recalibrated_subjects",
    "reoptimise",
    "trajectory_fit_data",
    "write_profile",
]
