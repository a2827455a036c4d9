"""The import rules of the design (../shared/DESIGN.md, "Layers, and who may import whom"),
enforced by parsing every import statement of the tree with ``ast``.

Every module of the three installed packages belongs to one layer:

=================  ===============================  ===========================================
layer              modules                          may import (project)
=================  ===============================  ===========================================
core               fcfca_uav.core                   core; third-party only numpy and scipy;
                                                    no sockets, no clocks, no pymavlink
mavlink            fcfca_uav.mavlink                core, mavlink (and pymavlink); no sockets
companion          fcfca_uav.companion              core, mavlink, companion
ground_station     ground_station                   core, mavlink, ground_station
sitl_harness       sitl_harness                     mavlink, core except the FCFCA algorithm
                                                    (forecast, coordination, solver, guidance
                                                    and the ``fcfca_uav.core`` root, which
                                                    re-exports them), sitl_harness
inputs             fcfca_uav.inputs                 core (its typed errors): the edge every command
                                                    shares (reading a text file, the CLI's number
                                                    types, Ctrl-C); every layer but core and
                                                    mavlink may import it
experiment         fcfca_uav.scenario, fcfca_uav    everything: the experiment layer (in-process
                   .cli (the ``fcfca`` command)     runner, sweep, fault matrix, full stack)
                                                    uses the core, the companion and the
                                                    simulator, and none of them imports it
=================  ===============================  ===========================================

pymavlink is imported by the mavlink layer alone (its generated dialect lives behind
``fcfca_uav.mavlink.codec``). Imports inside functions count like any other: a lazy
import is still a dependency.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fcfca_uav", "ground_station", "sitl_harness")

#: (module prefix, layer), longest prefix first
LAYER_OF = (
    ("fcfca_uav.core", "core"),
    ("fcfca_uav.mavlink", "mavlink"),
    ("fcfca_uav.companion", "companion"),
    ("fcfca_uav.scenario", "experiment"),
    ("fcfca_uav.cli", "experiment"),
    ("fcfca_uav.inputs", "inputs"),
    ("ground_station", "ground_station"),
    ("sitl_harness", "sitl_harness"),
    ("fcfca_uav", "root"),
)

#: layers each layer may import
MAY_IMPORT = {
    "core": {"core"},
    "mavlink": {"core", "mavlink"},
    "companion": {"core", "mavlink", "companion", "inputs"},
    "ground_station": {"core", "mavlink", "ground_station", "inputs"},
    "sitl_harness": {"core", "mavlink", "sitl_harness", "inputs"},
    "inputs": {"core"},
    "experiment": {"core", "mavlink", "companion", "ground_station", "sitl_harness",
                   "experiment", "inputs", "root"},
    "root": set(),
}

#: the FCFCA algorithm, which the simulator used to test it must not import
ALGORITHM = ("fcfca_uav.core.forecast", "fcfca_uav.core.coordination",
             "fcfca_uav.core.solver", "fcfca_uav.core.guidance")

SOCKETS = {"socket", "selectors", "asyncio", "ssl", "socketserver"}
CLOCKS = {"time"}
CORE_THIRD_PARTY = {"numpy", "scipy"}


def layer_of(module: str) -> str | None:
    for prefix, layer in LAYER_OF:
        if module == prefix or module.startswith(prefix + "."):
            return layer
    return None


def module_name(path: Path, root: Path) -> tuple[str, bool]:
    """Dotted name of ``path`` under ``root``, and whether it is a package ``__init__``."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts.pop()
    return ".".join(parts), is_pkg


def imports_of(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, absolute module) for every import in the file, relative ones resolved;
    ``from pkg import name`` yields ``pkg.name`` when that is a module of the tree, else
    ``pkg``."""
    name, is_pkg = module_name(path, root)
    package = name if is_pkg else name.rpartition(".")[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                if node.level > 1:
                    base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((node.lineno, sub if _is_project(sub)
                            and _project_module_exists(sub, root) else target))
    return out


def _is_project(module: str) -> bool:
    return module.split(".")[0] in PACKAGES


def _project_module_exists(module: str, root: Path) -> bool:
    p = root.joinpath(*module.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def violations(root: Path) -> list[str]:
    """Every import of the tree under ``root`` that breaks a rule, as 'file:line: why'."""
    found: list[str] = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            me, _ = module_name(path, root)
            mine = layer_of(me)
            where = f"{path.relative_to(root)}"
            for line, target in imports_of(path, root):
                top = target.split(".")[0]
                if _is_project(target):
                    theirs = layer_of(target)
                    if theirs not in MAY_IMPORT[mine]:
                        found.append(f"{where}:{line}: {mine} imports {target} ({theirs})")
                    elif mine == "sitl_harness" and (
                            target == "fcfca_uav.core"
                            or any(target == a or target.startswith(a + ".")
                                   for a in ALGORITHM)):
                        found.append(f"{where}:{line}: sitl_harness imports the FCFCA "
                                     f"algorithm ({target})")
                    continue
                if top == "pymavlink" and mine != "mavlink":
                    found.append(f"{where}:{line}: {mine} imports pymavlink (only "
                                 "fcfca_uav.mavlink may)")
                if mine in ("core", "mavlink") and top in SOCKETS:
                    found.append(f"{where}:{line}: {mine} imports {top} (no sockets)")
                if mine == "core":
                    if top in CLOCKS:
                        found.append(f"{where}:{line}: core imports {top} (no clocks: "
                                     "time is passed in)")
                    elif top not in sys.stdlib_module_names and top != "__future__" \
                            and top not in CORE_THIRD_PARTY | {"pymavlink"}:
                        found.append(f"{where}:{line}: core imports {top} (only stdlib, "
                                     "numpy, scipy)")
    return found


def test_every_module_has_a_layer():
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            name, _ = module_name(path, REPO)
            assert layer_of(name) is not None, name


def test_the_tree_follows_the_import_rules():
    bad = violations(REPO)
    assert not bad, "import rules of DESIGN.md broken:\n" + "\n".join(bad)


def test_the_experiment_layer_is_imported_by_nobody_below_it():
    """fcfca_uav.scenario imports sitl_harness and the companion; the one-way rule is
    that no module outside the experiment layer imports fcfca_uav.scenario."""
    users = set()
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            me, _ = module_name(path, REPO)
            if layer_of(me) == "experiment":
                continue
            if any(t == "fcfca_uav.scenario" or t.startswith("fcfca_uav.scenario.")
                   for _, t in imports_of(path, REPO)):
                users.add(me)
    assert not users
    # ...and the experiment layer really does use the layers below (the rule is not vacuous)
    exp = {t for p in (REPO / "fcfca_uav" / "scenario").rglob("*.py")
           for _, t in imports_of(p, REPO)}
    assert any(t.startswith("sitl_harness") for t in exp)


# --- the checker itself catches what it claims to catch ------------------------------

_BAD_TREE = {
    "fcfca_uav/__init__.py": "",
    "fcfca_uav/core/__init__.py": "",
    "fcfca_uav/core/forecast.py": "import time\nimport socket\nfrom pymavlink import mavutil\n",
    "fcfca_uav/core/other.py": "import numpy\nimport rich\nfrom . import forecast\n",
    "fcfca_uav/mavlink/__init__.py": "",
    "fcfca_uav/mavlink/codec.py": "from ..companion import daemon\nimport pymavlink\n",
    "fcfca_uav/companion/__init__.py": "",
    "fcfca_uav/companion/daemon.py": "from fcfca_uav.scenario import runner\n",
    "fcfca_uav/scenario/__init__.py": "",
    "fcfca_uav/scenario/runner.py": "import sitl_harness.autopilot\nimport fcfca_uav.companion\n",
    "ground_station/__init__.py": "",
    "ground_station/station.py": "def f():\n    from fcfca_uav.companion import daemon\n",
    "sitl_harness/__init__.py": "",
    "sitl_harness/autopilot.py": "from fcfca_uav.core.forecast import forecast\n"
                                 "from fcfca_uav.core import other\nimport pymavlink\n",
}


@pytest.fixture
def bad_tree(tmp_path):
    for rel, text in _BAD_TREE.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_the_checker_reports_each_kind_of_violation(bad_tree):
    got = violations(bad_tree)
    text = "\n".join(got)
    assert "core/forecast.py:1: core imports time (no clocks" in text
    assert "core/forecast.py:2: core imports socket (no sockets)" in text
    assert "core/forecast.py:3: core imports pymavlink" in text
    assert "core/other.py:2: core imports rich (only stdlib" in text
    assert "mavlink/codec.py:1: mavlink imports fcfca_uav.companion" in text
    assert "companion/daemon.py:1: companion imports fcfca_uav.scenario" in text
    assert "ground_station/station.py:2: ground_station imports fcfca_uav.companion" in text
    assert "sitl_harness/autopilot.py:1: sitl_harness imports the FCFCA algorithm" in text
    assert "sitl_harness/autopilot.py:3: sitl_harness imports pymavlink" in text
    # allowed: numpy in core, relative import inside core, pymavlink in mavlink,
    # the experiment layer importing the simulator and the companion, a non-algorithm
    # core module in the simulator
    assert not any("other.py:1" in g or "other.py:3" in g for g in got)
    assert not any("codec.py:2" in g for g in got)
    assert not any("scenario/runner.py" in g for g in got)
    assert not any("autopilot.py:2" in g for g in got)
    assert len(got) == 9, text
