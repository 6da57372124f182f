"""The import rules of docs/architecture.md, checked on every module's imports (parsed with
`ast`, so imports inside functions count and nothing is imported to check them).

Imports run one way: sweeps → jaxswing → hardware_analysis → hardware_bridge. Inside jaxswing,
models → nlp → problems → profiles → hilo → pipeline, with runtime for problems and above.
"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("jaxswing", "hardware_analysis", "hardware_bridge", "sweeps")

# The jaxswing subpackages each one may import (besides itself and the top-level private modules).
MAY_IMPORT = {
    "models": set(),
    "runtime": set(),
    "nlp": {"models"},
    "problems": {"models", "nlp", "runtime"},
    "profiles": {"models", "nlp", "problems", "runtime"},
    "hilo": {"models", "nlp", "problems", "profiles", "runtime"},
    "pipeline": {"models", "nlp", "problems", "profiles", "hilo", "runtime"},
}
TOP_PRIVATE = {"_float64", "_pytree", "_version"}
JAX_FAMILY = {"jax", "jaxlib", "diffrax", "equinox", "optax", "optimistix", "lineax"}
# Top-level names each package must never import.
FORBIDDEN = {
    "hardware_bridge": JAX_FAMILY | {"jaxswing", "hardware_analysis", "sweeps"},
    "hardware_analysis": JAX_FAMILY | {"jaxswing", "sweeps"},
    "jaxswing": {"sweeps"},
}


def module_imports(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """Every module under `root/<package>` → the absolute names it imports, anywhere in its
    body. `from X import y` counts as X.y: y may be a submodule, and X.y names X's package
    for every rule below."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            is_init = parts[-1] == "__init__"
            module = ".".join(parts[:-1] if is_init else parts)
            # A relative import resolves against the package the module is in.
            here = module.split(".") if is_init else module.split(".")[:-1]
            names = set()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
                if isinstance(node, ast.Import):
                    names.update(alias.name for alias in node.names)
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = here[: len(here) - (node.level - 1)]
                        stem = ".".join(base + ([node.module] if node.module else []))
                    else:
                        stem = node.module
                    names.update(f"{stem}.{alias.name}" for alias in node.names)
            found[module] = names
    return found


def _subpackage(name: str) -> str | None:
    """'jaxswing.models._leg' → 'models'; the root and its private modules → None."""
    parts = name.split(".")
    if parts[0] != "jaxswing" or len(parts) < 2 or parts[1] in TOP_PRIVATE:
        return None
    return parts[1]


def violations(imports: dict[str, set[str]]) -> list[str]:
    """Every import that breaks a rule, as 'module imports name: why'."""
    bad = []
    for module, names in sorted(imports.items()):
        package = module.split(".")[0]
        own = _subpackage(module)
        for name in sorted(names):
            top = name.split(".")[0]
            if top in FORBIDDEN.get(package, set()):
                bad.append(f"{module} imports {name}: {package} must not import {top}")
                continue
            if package != "jaxswing" or top != "jaxswing":
                continue
            parts = name.split(".")
            if module in {f"jaxswing.{p}" for p in TOP_PRIVATE}:
                if name != module:
                    bad.append(f"{module} imports {name}: it must import nothing of jaxswing")
                continue
            if own is None:  # the package root re-exports the subpackages
                continue
            if name == "jaxswing":
                bad.append(f"{module} imports {name}: the root imports every subpackage")
                continue
            target = _subpackage(name)
            if target is None or target == own:
                continue
            if target not in MAY_IMPORT:
                bad.append(f"{module} imports {name}: the root imports every subpackage")
            elif target not in MAY_IMPORT[own]:
                bad.append(f"{module} imports {name}: {own} may not import {target}")
            elif len(parts) > 2 and parts[2].startswith("_"):
                bad.append(f"{module} imports {name}: another subpackage's private module")
    return bad


def subpackage_cycles(imports: dict[str, set[str]]) -> list[list[str]]:
    """Cycles in the graph of jaxswing subpackages (an edge for any import between them)."""
    edges: dict[str, set[str]] = {}
    for module, names in imports.items():
        own = _subpackage(module)
        if own is None:
            continue
        for name in names:
            target = _subpackage(name)
            if target is not None and target != own:
                edges.setdefault(own, set()).add(target)
    cycles, done = [], set()

    def visit(node, path):
        if node in path:
            cycles.append(path[path.index(node) :] + [node])
            return
        if node in done:
            return
        for nxt in sorted(edges.get(node, ())):
            visit(nxt, path + [node])
        done.add(node)

    for node in sorted(edges):
        visit(node, [])
    return cycles


@pytest.fixture(scope="module")
def repository_imports():
    return module_imports(REPO)


def test_the_checker_sees_every_package(repository_imports):
    for module in (
        "jaxswing",
        "jaxswing.models._leg",
        "jaxswing.nlp._solver",
        "jaxswing.problems._eq3",
        "jaxswing.profiles._reoptimise",
        "jaxswing.pipeline._plots",
        "jaxswing.runtime",
        "hardware_analysis.emg",
        "hardware_bridge.loop",
        "sweeps.freq_weight",
    ):
        assert module in repository_imports
    # A relative import inside a function: profiles may use problems.
    assert any(
        name.startswith("jaxswing.problems.")
        for name in repository_imports["jaxswing.profiles._reoptimise"]
    )


def test_the_repository_follows_the_import_rules(repository_imports):
    assert violations(repository_imports) == []


def test_no_import_cycles_between_jaxswing_subpackages(repository_imports):
    assert subpackage_cycles(repository_imports) == []


# A planted file → (its source, what its violation must say).
PLANTED = {
    "jaxswing/models/_bad.py": (
        "def f():\n    from ..problems import calibrate\n",
        "models may not import problems",
    ),
    "jaxswing/nlp/_bad.py": (
        "from jaxswing.runtime import map_in_chunks\n",
        "nlp may not import runtime",
    ),
    "jaxswing/runtime/_bad.py": ("from .. import models\n", "runtime may not import models"),
    "jaxswing/profiles/_bad.py": (
        "from ..pipeline import wait_for_figures\n",
        "profiles may not import pipeline",
    ),
    "jaxswing/pipeline/_bad.py": (
        "from ..problems import _eq3\n",
        "another subpackage's private module",
    ),
    "jaxswing/problems/_bad.py": ("import jaxswing\n", "the root imports every subpackage"),
    "jaxswing/problems/_bad_root.py": (
        "from jaxswing import solve_pendulum\n",
        "the root imports every subpackage",
    ),
    "jaxswing/_pytree.py": (
        "from .models import rollout\n",
        "it must import nothing of jaxswing",
    ),
    "jaxswing/_bad.py": ("import sweeps.freq_weight\n", "jaxswing must not import sweeps"),
    "hardware_bridge/bad.py": (
        "def f():\n    import jax.numpy\n",
        "hardware_bridge must not import jax",
    ),
    "hardware_bridge/sub/bad.py": (
        "from hardware_analysis import emg\n",
        "hardware_bridge must not import hardware_analysis",
    ),
    "hardware_analysis/bad.py": (
        "from jaxswing.profiles import family_torque\n",
        "hardware_analysis must not import jaxswing",
    ),
}


@pytest.mark.parametrize("path", sorted(PLANTED))
def test_a_planted_violation_is_reported(tmp_path, path):
    source, expected = PLANTED[path]
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    planted = tmp_path / path
    planted.parent.mkdir(parents=True, exist_ok=True)
    planted.write_text(source)
    module = ".".join(Path(path).with_suffix("").parts)
    found = violations(module_imports(tmp_path))
    assert any(v.startswith(f"{module} imports ") and expected in v for v in found), found


def test_allowed_imports_are_not_reported(tmp_path):
    files = {
        "jaxswing/__init__.py": "from . import models, pipeline\nfrom ._version import v\n",
        "jaxswing/nlp/_solver.py": "from .. import models\nfrom .._float64 import check\n",
        "jaxswing/profiles/_reoptimise.py": "def f():\n    from ..problems import solve_eq3\n",
        "jaxswing/pipeline/_stages.py": "from hardware_analysis import paper\nimport jax\n",
        "hardware_analysis/bridge_log.py": "from hardware_bridge.log import read\n",
        "sweeps/job.py": "import jaxswing\nfrom jaxswing.problems import _eq3\n",
    }
    for path, source in files.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(source)
    (tmp_path / "hardware_bridge").mkdir()
    assert violations(module_imports(tmp_path)) == []


def test_a_planted_cycle_is_found(tmp_path):
    files = {
        "jaxswing/nlp/_a.py": "from ..problems import x\n",
        "jaxswing/problems/_b.py": "from ..profiles import y\n",
        "jaxswing/profiles/_c.py": textwrap.dedent(
            """\
            def f():
                from jaxswing.nlp import z
            """
        ),
    }
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    for path, source in files.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(source)
    cycles = subpackage_cycles(module_imports(tmp_path))
    assert ["nlp", "problems", "profiles", "nlp"] in cycles
