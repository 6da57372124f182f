"""The paper's published numbers (Tables 1–6), as data, for side-by-side comparison.

All values are **fractions** (−0.3703 for the paper's "−37.03 %"), as stored everywhere in this
project; tables for people multiply by 100.

- `TABLE1`: percent change of the RMS biological torque in simulation vs the unassisted muscle
  model (eq. 4), profile → {frequency factor: fraction}.
- `TABLE2`: percent change of normalised EMG vs free swinging with no exoskeleton (NE), eq. 5.
- `TABLE3`: the same vs swinging in the unpowered exoskeleton (zero assistance, ZA), eq. 5.
- `TABLE4`, `TABLE5`, `TABLE6`: row ("Simulation", "No Device", "Unpowered") → {group: fraction}
  for low vs high frequency, general vs positive work, pendulum- vs muscle-derived profiles.
  Each is the plain mean of the cells of Table 1 / 2 / 3 in that group (`GROUPS`); the published
  numbers agree with that to 0.01 percentage point, which `tests/test_hardware_compare.py` checks.
- `AVERAGES`: section 3.3.1's averages over all profiles and frequencies.
"""

from __future__ import annotations

PROFILES = ("RMS", "PKK", "DISMM", "RMS-PW", "PKK-PW", "DISMM-PW")
FREQUENCY_FACTORS = (0.8, 0.9, 1.1, 1.2)


def _table(rows_pct: dict[str, tuple[float, float, float, float]]) -> dict[str, dict]:
    # Typed in as printed (percent) so the source reads like the paper; stored as fractions.
    return {
        name: {k: round(v / 100.0, 6) for k, v in zip(FREQUENCY_FACTORS, row, strict=True)}
        for name, row in rows_pct.items()
    }


TABLE1 = _table(
    {
        "RMS": (-37.03, -31.45, -15.86, -20.72),
        "PKK": (-28.03, -20.66, -4.21, -9.07),
        "DISMM": (-41.55, -29.06, -11.10, -17.69),
        "RMS-PW": (-37.62, -27.36, -15.85, -20.75),
        "PKK-PW": (-33.31, -4.00, -10.41, -8.91),
        "DISMM-PW": (-33.02, -22.34, -7.35, -15.19),
    }
)

TABLE2 = _table(
    {
        "RMS": (-27.87, 8.14, -17.59, -33.81),
        "PKK": (-16.38, -28.69, -33.35, -26.49),
        "DISMM": (-22.17, -23.03, -31.15, -35.67),
        "RMS-PW": (-26.34, 14.51, -28.95, -33.95),
        "PKK-PW": (-19.14, -29.00, -27.44, -34.93),
        "DISMM-PW": (-22.29, -3.92, -33.21, -35.88),
    }
)

TABLE3 = _table(
    {
        "RMS": (-21.75, 2.12, -13.78, -19.13),
        "PKK": (-9.28, -32.66, -30.27, -10.19),
        "DISMM": (-15.57, -27.32, -27.97, -21.41),
        "RMS-PW": (-20.09, 8.13, -25.66, -19.30),
        "PKK-PW": (-12.28, -32.95, -24.09, -20.50),
        "DISMM-PW": (-15.69, -9.27, -30.12, -21.66),
    }
)

# Rows of Tables 4–6, in the paper's order, and which table feeds each.
ROWS = ("Simulation", "No Device", "Unpowered")
ROW_SOURCE = {"Simulation": TABLE1, "No Device": TABLE2, "Unpowered": TABLE3}

# Group definitions of Tables 4–6: group → the (profile, frequency factor) cells averaged.
GROUPS = {
    "table4": {
        "Low Frequency": tuple((p, k) for p in PROFILES for k in (0.8, 0.9)),
        "High Frequency": tuple((p, k) for p in PROFILES for k in (1.1, 1.2)),
    },
    "table5": {
        "General Work": tuple((p, k) for p in ("RMS", "PKK", "DISMM") for k in FREQUENCY_FACTORS),
        "Positive Work": tuple(
            (p, k) for p in ("RMS-PW", "PKK-PW", "DISMM-PW") for k in FREQUENCY_FACTORS
        ),
    },
    "table6": {
        # RMS and PKK come from the pendulum model (and their PW twins); DISMM from the muscle model.
        "Simple Pendulum": tuple(
            (p, k) for p in ("RMS", "PKK", "RMS-PW", "PKK-PW") for k in FREQUENCY_FACTORS
        ),
        "Muscle Model": tuple((p, k) for p in ("DISMM", "DISMM-PW") for k in FREQUENCY_FACTORS),
    },
}

TABLE4 = {
    "Simulation": {"Low Frequency": -0.2879, "High Frequency": -0.1309},
    "No Device": {"Low Frequency": -0.1635, "High Frequency": -0.3104},
    "Unpowered": {"Low Frequency": -0.1555, "High Frequency": -0.2201},
}

TABLE5 = {
    "Simulation": {"General Work": -0.2220, "Positive Work": -0.1968},
    "No Device": {"General Work": -0.2401, "Positive Work": -0.2338},
    "Unpowered": {"General Work": -0.1893, "Positive Work": -0.1862},
}

TABLE6 = {
    "Simulation": {"Simple Pendulum": -0.2033, "Muscle Model": -0.2216},
    "No Device": {"Simple Pendulum": -0.2258, "Muscle Model": -0.2592},
    "Unpowered": {"Simple Pendulum": -0.1761, "Muscle Model": -0.2113},
}

GROUP_TABLES = {"table4": TABLE4, "table5": TABLE5, "table6": TABLE6}
GROUP_TITLES = {
    "table4": "Comparing effects of low vs high frequency",
    "table5": "Comparing effects of type of work allowed by optimization",
    "table6": "Comparing effects of model complexity on muscle energy",
}

# Section 3.3.1: "Simulation results average out at a reduction of 20.94% while [...] free
# swinging average out to a decrease of 23.69%."
AVERAGES = {"Simulation": -0.2094, "No Device": -0.2369}
