"""The angle-based profile families (RMS, PKK, DISMM and their positive-work twins): their
torque curves, the fit to the discrete optima, the re-optimisation on the muscle leg, the
validation against the unassisted swing (eq. 4), the robust design over a population of
subjects (`_robust`: optax and the sample-average problem; the sweep's `robust` stage), the
simulated trial on the worn device (`_trial`), and the export as `jaxswing.profile/1` JSON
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
from ._rig_law import RigLaw, RigState, profile_table, rig_law, rig_step, table_torque
from ._robust import (
    HELD_OUT_SEED,
    SAA_SEED,
    TRAIN_SEED,
    RobustOptions,
    cvar,
    design_populations,
    design_spreads,
    design_subjects,
    optax_reoptimise,
    paired_comparison,
    population_losses,
    population_terms,
    pr_figures,
    risk,
    saa_reoptimise,
    subject_losses,
)
from ._trial import (
    N_CYCLES,
    TrialDevice,
    batch_trial,
    simulate_trial,
    ticks_for,
    trial_vector_field,
    wearing,
    worn_device,
)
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
    "HELD_OUT_SEED",
    "N_CYCLES",
    "N_SUBJECTS",
    "PROFILE_NAMES",
    "SAA_SEED",
    "SMOOTHING_DEG",
    "TRAIN_SEED",
    "FamilyBounds",
    "FitOptions",
    "FitResult",
    "RigLaw",
    "RigState",
    "RobustOptions",
    "TrialDevice",
    "batch_trial",
    "cvar",
    "default_limits",
    "design_populations",
    "design_spreads",
    "design_subjects",
    "export_profile",
    "family_torque",
    "family_torque_rad",
    "fit_family",
    "fit_trajectories",
    "fit_trajectory",
    "forward_swing_torque",
    "jax_evaluate",
    "optax_reoptimise",
    "paired_comparison",
    "paired_significance",
    "params_from_dict",
    "params_to_dict",
    "perturbed_subjects",
    "population_losses",
    "population_rms_bio_torque",
    "population_summary",
    "population_terms",
    "pr_figures",
    "profile_document",
    "profile_filename",
    "profile_name",
    "profile_table",
    "recalibrated_subjects",
    "reoptimise",
    "rig_law",
    "rig_step",
    "risk",
    "saa_reoptimise",
    "simulate_trial",
    "subject_losses",
    "table_torque",
    "ticks_for",
    "trajectory_fit_data",
    "trial_vector_field",
    "wearing",
    "worn_device",
    "write_profile",
]
