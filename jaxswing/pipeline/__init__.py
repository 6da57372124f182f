"""The sweep's stages (pendulum → muscle → profiles → trials, robust), its figures, tables and report; run by
`sweeps/freq_weight.py`. The top of the import graph: it may import every other subpackage,
and nothing imports it.
"""

from ._plots import wait as wait_for_figures
from ._profiles_stage import run as profiles_stage
from ._profiles_stage import write_report
from ._robust_stage import run as robust_stage
from ._stages import header, muscle_stage, pendulum_stage
from ._trials_stage import run as trials_stage

__all__ = [
    "header",
    "muscle_stage",
    "pendulum_stage",
    "profiles_stage",
    "robust_stage",
    "trials_stage",
    "wait_for_figures",
    "write_report",
]
