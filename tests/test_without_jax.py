"""The hardware side's analysis runs where JAX cannot be imported (a lab laptop, the Pi):
`sweeps/hardware_compare.py` on a synthetic session and the bridge-log analysis on a simulated
run's log, each in a process in which importing jax, jaxswing or their libraries fails."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Runs `sys.argv[1]` (a script, or `-m module`) with the JAX side made unimportable, then
# reports which of the blocked packages anything managed to load.
BLOCKED_RUN = r"""
import importlib.abc, runpy, sys
BLOCKED = {"jax", "jaxlib", "optax", "diffrax", "equinox", "optimistix", "jaxswing"}
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the hardware analysis must not import it")
        return None
sys.meta_path.insert(0, Blocker())
for name in BLOCKED:
    sys.modules.pop(name, None)
try:
    import jax  # noqa: F401
except ImportError:
    pass
else:
    raise SystemExit("blocker failed")
target, args = sys.argv[1], sys.argv[2:]
status = 0
try:
    if target == "-m":
        sys.argv = [args[0], *args[1:]]
        runpy.run_module(args[0], run_name="__main__", alter_sys=True)
    else:
        sys.argv = [target, *args]
        runpy.run_path(target, run_name="__main__")
except SystemExit as e:
    status = e.code or 0
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED and sys.modules[m])
print("LOADED", loaded, file=sys.stderr)
sys.exit(status)
"""


def run_blocked(*args):
    return subprocess.run(
        [sys.executable, "-c", BLOCKED_RUN, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )


def test_the_blocker_blocks():
    proc = run_blocked("-m", "jaxswing")
    assert proc.returncode != 0 and "jaxswing is blocked" in proc.stderr


@pytest.mark.slow
def test_hardware_compare_runs_without_jax(tmp_path):
    synthetic = run_blocked(ROOT / "sweeps" / "synthetic_session.py", "--out", tmp_path / "s")
    assert synthetic.returncode == 0, synthetic.stderr[-2000:]
    out = tmp_path / "out"
    proc = run_blocked(
        ROOT / "sweeps" / "hardware_compare.py", tmp_path / "s" / "session.json", "--out", out
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "LOADED []" in proc.stderr
    hardware = json.loads((out / "hardware.json").read_text())
    assert hardware["synthetic"] is True and len(hardware["results"]) == 24  # 6 profiles x 4 k
    assert set(hardware["tables"]) >= {"table4", "table5", "table6"}


@pytest.mark.slow
def test_bridge_log_analysis_runs_without_jax(tmp_path):
    profile = ROOT / "hardware_bridge" / "examples" / "RMS_90.json"
    log = tmp_path / "run.csv"
    bridge = run_blocked(
        "-m", "hardware_bridge", "run", profile, "--sim", "--sim-clock", "simulated",
        "--duration", "1", "--log", log,
    )  # fmt: skip
    assert bridge.returncode == 0, bridge.stderr[-2000:]
    proc = run_blocked(
        "-m", "hardware_analysis.bridge_log", log, "--profile", profile, "--out", tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "LOADED []" in proc.stderr
    summary = json.loads((tmp_path / "run.summary.json").read_text())
    assert summary["timing"]["cycles"] > 0
