"""The bridge installs on its own (`pip install ./hardware_bridge`): numpy, python-can and
jsonschema, nothing of jaxswing's scientific stack."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest
from bridge_helpers import REPO

import hardware_bridge

BRIDGE_PYPROJECT = REPO / "hardware_bridge" / "pyproject.toml"
ALLOWED = {"numpy", "python-can", "jsonschema"}
FORBIDDEN = {"jax", "jaxlib", "optax", "diffrax", "equinox", "scipy", "matplotlib", "jaxswing"}


def _name(requirement: str) -> str:
    requirement = requirement.strip()
    for stop in "<>=!~;[ ":
        requirement = requirement.split(stop)[0]
    return requirement.strip().lower()


def test_bridge_distribution_declares_only_the_bridge_requirements():
    project = tomllib.loads(BRIDGE_PYPROJECT.read_text())["project"]
    names = {_name(r) for r in project["dependencies"]}
    assert names == ALLOWED
    extras = project["optional-dependencies"]
    assert {_name(r) for r in extras["spi"]} == {"spidev"}
    assert {_name(r) for r in extras["gpio"]} == {"rpi.gpio"}
    assert project["scripts"]["hardware_bridge"] == "hardware_bridge.cli:main"
    assert not FORBIDDEN & {_name(r) for reqs in extras.values() for r in reqs}


def test_bridge_distribution_ships_every_data_file():
    config = tomllib.loads(BRIDGE_PYPROJECT.read_text())["tool"]["setuptools"]
    assert config["package-dir"] == {"hardware_bridge": "."}
    data = config["package-data"]["hardware_bridge"]
    assert "*.json" in data and "examples/*.json" in data


@pytest.mark.slow
def test_built_wheel_metadata(tmp_path):
    # Built from a copy, so the build's own folders never land in the source tree.
    source = tmp_path / "hardware_bridge"
    shutil.copytree(
        REPO / "hardware_bridge",
        source,
        ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"),
    )
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), "."],
        cwd=source,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    if proc.returncode != 0 and "No matching distribution" in proc.stderr:
        pytest.skip("no package index reachable to fetch setuptools for the build")
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        meta = z.read(next(n for n in names if n.endswith("METADATA"))).decode()
    assert f"Version: {hardware_bridge.__version__}" in meta
    required = {
        _name(line.split(":", 1)[1])
        for line in meta.splitlines()
        if line.startswith("Requires-Dist:") and "extra ==" not in line
    }
    assert required == ALLOWED
    for shipped in ("ak70_10.json", "ak60_6.json", "ak80_9.json", "ak10_9.json", "cli.py"):
        assert f"hardware_bridge/{shipped}" in names
    assert "hardware_bridge/examples/DISMM-PW_80.json" in names
