"""The simulation's prediction s(x): eq. 4's PR of a family profile on calibrated subjects.

PR = (RMS τ_b with the profile − RMS τ_b unassisted) / RMS τ_b unassisted, from
`population_rms_bio_torque` with the zero profile as the unassisted reference. One call
simulates every (subject, profile) pair in one compiled program; the block holds exactly the
population given, so a one-subject prior does not pay for 50 padded rows.
"""

from __future__ import annotations

import jax
import numpy as np

from ..models import DEFAULT_SUBSTEPS
from ..profiles import population_rms_bio_torque


def simulation_prior(subjects, family, params, substeps=DEFAULT_SUBSTEPS):
    """PR (fraction) of every subject with every profile.

    **Arguments:**

    - `subjects`: a batch of calibrated `MuscleLeg`s (leaves with one leading axis).
    - `family`: the family of every profile; `params`: (n, n_params) parameter vectors.

    **Returns:** (n_subjects, n) array; non-finite values (a swing that blew up) become +1,
    i.e. the profile doubles the biological torque, which no search should pick.
    """
    params = np.asarray(params, float)
    n_sub = jax.tree.leaves(subjects)[0].shape[0]
    families = ["rms"] + [family] * len(params)
    vecs = [np.zeros(4)] + list(params)
    rms = np.asarray(
        population_rms_bio_torque(subjects, families, vecs, substeps, rows_per_device=n_sub)
    )
    pr = (rms[:, 1:] - rms[:, :1]) / rms[:, :1]
    return np.where(np.isfinite(pr), pr, 1.0)
