"""The simulation's prediction s(x) of a family profile, in two kinds.

- `"emg"` ([`trial_prior`][]): the trial simulation's predicted eq. 5 change against the
  unpowered device, (EMG with the profile − EMG in ZA) / EMG in ZA, the quantity the rig's
  cost measures. It is the pre-registered headline variant of docs/fidelity.md: Winter leg
  segment, device worn, back-and-forth swinging to the metronome, the human's PID gains
  adapted in every condition (`profiles._trial`).
- `"pr"` ([`simulation_prior`][]): eq. 4's PR of the nominal solve's single swing, (RMS τ_b
  with the profile − unassisted) / unassisted: about a hundred times cheaper, used by the
  benchmark's synthetic people.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import runtime
from ..models import DEFAULT_SUBSTEPS, Subject, natural_frequency
from ..profiles import (
    batch_trial,
    params_to_dict,
    population_rms_bio_torque,
    profile_document,
    profile_table,
    rig_law,
    ticks_for,
    worn_device,
)

PRIOR_KINDS = ("emg", "pr")
TRIAL_SEGMENT = "winter"
"""The trial prior's leg segment (the fidelity headline's)."""


def _finite_or_worst(change):
    # A swing that blew up becomes +1 (the profile doubles the cost), which no search picks.
    change = np.asarray(change, float)
    return np.where(np.isfinite(change), change, 1.0)


def simulation_prior(subjects, family, params, substeps=DEFAULT_SUBSTEPS):
    """PR (fraction) of every subject with every profile.

    **Arguments:**

    - `subjects`: a batch of calibrated `MuscleLeg`s (leaves with one leading axis).
    - `family`: the family of every profile; `params`: (n, n_params) parameter vectors.

    **Returns:** (n_subjects, n) array; non-finite values become +1.

    One call simulates every (subject, profile) pair in one compiled program; the block
    holds exactly the population given, so a one-subject prior does not pay for 50 padded
    rows.
    """
    params = np.asarray(params, float)
    n_sub = jax.tree.leaves(subjects)[0].shape[0]
    families = ["rms"] + [family] * len(params)
    vecs = [np.zeros(4)] + list(params)
    rms = np.asarray(
        population_rms_bio_torque(subjects, families, vecs, substeps, rows_per_device=n_sub)
    )
    return _finite_or_worst((rms[:, 1:] - rms[:, :1]) / rms[:, :1])


def trial_prior(family, params, positive_work, freq_factor, subject: Subject | None = None):
    """The trial simulation's predicted EMG change against ZA (fraction) of every profile.

    **Arguments:**

    - `family`, `positive_work`: the profiles' family and work mode; `params`: (n, n_params).
    - `freq_factor`: the metronome's frequency factor (× NF).
    - `subject`: the body and device (default `Subject()`); its leg is simulated with the
      `TRIAL_SEGMENT` segment and calibrated to the metronome unassisted.

    **Returns:** (n,) array; non-finite values become +1.

    Costs about half a second of CPU per profile after a compile of about half a minute
    (the gains' adaptation dominates).
    """
    from ..problems import calibrate

    subject = Subject() if subject is None else subject
    leg_subject = dataclasses.replace(subject, segment_model=TRIAL_SEGMENT)
    models, _ = calibrate([freq_factor], leg_subject.muscle_leg())
    model = jax.tree.map(lambda x: x[0], models)
    law = rig_law(subject.device)
    freq_hz = float(freq_factor) * float(natural_frequency(subject.leg_params()))
    params = np.asarray(params, float)
    tables = [
        profile_table(_document(family, p, positive_work, freq_factor, freq_hz)) for p in params
    ]
    tables = [np.zeros_like(tables[0])] + tables  # ZA first
    devices = [worn_device(subject.device)] + [worn_device(subject.device, 1.0)] * len(params)
    rows = [(model, d, t, law, 1.0) for d, t in zip(devices, tables)]
    batch = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, float) for x in xs]), *rows)
    n_ticks = ticks_for([model.controller.swing_time_s], law.rate_hz)
    result = jax.device_get(runtime.run_blocks(batch_trial(n_ticks, True), batch))[0]
    emg = np.asarray(result["emg_metric"], float)
    return _finite_or_worst((emg[1:] - emg[0]) / emg[0])


def _document(family, vec, positive_work, freq_factor, freq_hz):
    return profile_document(
        None,
        family,
        positive_work,
        freq_factor,
        freq_hz,
        params_to_dict(family, vec),
        provenance={"model": "muscle", "cost": "hilo"},
    )
