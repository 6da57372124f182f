import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)

# One compilation cache for the test process and the sweeps it starts: the same solvers are
# compiled in several tests (and subprocesses) and the muscle ones take about a minute each.
_CACHE = Path(__file__).resolve().parents[1] / ".pytest_cache" / "xla"
os.environ.setdefault("JAXSWING_CACHE_DIR", str(_CACHE))
jax.config.update("jax_compilation_cache_dir", os.environ["JAXSWING_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

from jaxswing.models._params import FREQUENCY_FACTORS as DEFAULT_FREQS


@pytest.fixture(scope="session")
def rms_solutions():
    """The minimum-RMS pendulum optimum at the four default frequencies, both work modes."""
    from jaxswing.problems._pendulum_ocp import pendulum_problem, solve_pendulum

    cases = [(pw, k) for pw in (False, True) for k in DEFAULT_FREQS]
    results = solve_pendulum([pendulum_problem("rms", pw, k) for pw, k in cases])
    return dict(zip(cases, results))
