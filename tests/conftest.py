import jax
import pytest

jax.config.update("jax_enable_x64", True)

from jaxswing.params import FREQUENCY_FACTORS as DEFAULT_FREQS


@pytest.fixture(scope="session")
def rms_solutions():
    """The minimum-RMS pendulum optimum at the four default frequencies, both work modes."""
    from jaxswing.solve import pendulum_problem, solve_pendulum

    cases = [(pw, k) for pw in (False, True) for k in DEFAULT_FREQS]
    results = solve_pendulum([pendulum_problem("rms", pw, k) for pw, k in cases])
    return dict(zip(cases, results))
