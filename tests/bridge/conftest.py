"""Fixtures for the hardware_bridge tests (plain numpy + python-can; no JAX anywhere)."""

from __future__ import annotations

import copy

import pytest
from bridge_helpers import DISMM, example_doc


@pytest.fixture
def dismm_doc():
    return copy.deepcopy(example_doc(DISMM))
