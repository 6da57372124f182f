"""Helpers shared by the hardware_bridge tests (a plain module: `conftest` is for fixtures).

A unique module name, so that it cannot be confused with another test folder's conftest.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from hardware_bridge.profile import EXAMPLES_DIR

REPO = Path(__file__).resolve().parents[2]
DISMM = EXAMPLES_DIR / "DISMM-PW_80.json"
RMS = EXAMPLES_DIR / "RMS_90.json"
PKK = EXAMPLES_DIR / "PKK-PW_110.json"
EXAMPLES = (DISMM, RMS, PKK)


def bridge_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "hardware_bridge", *map(str, args)]


def run_bridge(*args, timeout=60, **kwargs) -> subprocess.CompletedProcess:
    """Run the CLI in a fresh interpreter, as a user would."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        bridge_cmd(*args),
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=env,
        **kwargs,
    )


def signal_mid_run(cmd, log, sig, rows: int, wait_s: float, cwd) -> tuple[int, str]:
    """Start `cmd` (a bridge run logging to `log`), send it `sig` once the log has `rows`
    cycles (or after `wait_s`), and return its exit status and stderr."""
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if log.exists() and len(log.read_text().splitlines()) > rows:
                break
            time.sleep(0.05)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err


def read_log(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def example_doc(path=DISMM) -> dict:
    return json.loads(Path(path).read_text())
