"""The import rules of the design (../shared/DESIGN.md, "Layers, and who may import whom"),
enforced by parsing every import statement of the tree with ``ast``.

Two tables, both enforced. First the installed packages, which depend one way:

==================  =====================================================
package             may import (project)
==================  =====================================================
``fcfca_uav``       itself only: the core, the MAVLink adapters, the
                    companion and the inputs edge import neither
                    ``sitl_harness``, ``ground_station`` nor ``fcfca_lab``
``sitl_harness``    ``fcfca_uav``, itself (never ``fcfca_lab``)
``ground_station``  ``fcfca_uav``, itself (never ``fcfca_lab``)
``fcfca_lab``       everything: the experiment code (scenario files, the
                    in-process runner, sweeps, the fault matrix, the full
                    stack, the ``fcfca`` command)
==================  =====================================================

Then, inside them, every module belongs to one layer:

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
experiment         fcfca_lab (its scenario          everything: the experiment layer (in-process
                   package and ``fcfca_lab.cli``,   runner, sweep, fault matrix, full stack)
                   the ``fcfca`` command)           uses the core, the companion and the
                                                    simulator, and none of them imports it
=================  ===============================  ===========================================

pymavlink is imported by the mavlink layer alone (its generated dialect lives behind
``fcfca_uav.mavlink.codec``). Imports inside functions count like any other: a lazy
import is still a dependency.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fcfca_uav", "ground_station", "sitl_harness", "fcfca_lab")

#: installed packages each package may import: they depend one way
PACKAGE_MAY_IMPORT = {
    "fcfca_uav": {"fcfca_uav"},
    "sitl_harness": {"fcfca_uav", "sitl_harness"},
    "ground_station": {"fcfca_uav", "ground_station"},
    "fcfca_lab": {"fcfca_uav", "sitl_harness", "ground_station", "fcfca_lab"},
}

#: (module prefix, layer), longest prefix first
LAYER_OF = (
    ("fcfca_uav.core", "core"),
    ("fcfca_uav.mavlink", "mavlink"),
    ("fcfca_uav.companion", "companion"),
    ("fcfca_lab", "experiment"),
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
                    if top not in PACKAGE_MAY_IMPORT[pkg]:
                        found.append(f"{where}:{line}: package {pkg} imports {target} "
                                     f"(package {top}: {pkg} may import only "
                                     f"{', '.join(sorted(PACKAGE_MAY_IMPORT[pkg]))})")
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


def _imports_of_package(pkg: str) -> dict[str, set[str]]:
    """module -> the project modules it imports, for every module of ``pkg``."""
    out = {}
    for path in (REPO / pkg).rglob("*.py"):
        me, _ = module_name(path, REPO)
        out[me] = {t for _, t in imports_of(path, REPO) if _is_project(t)}
    return out


def test_the_experiment_package_is_imported_by_no_other_package():
    """fcfca_lab imports sitl_harness, the companion and the core; the one-way rule is
    that no module of fcfca_uav, sitl_harness or ground_station imports fcfca_lab."""
    users = {me for pkg in PACKAGES if pkg != "fcfca_lab"
             for me, targets in _imports_of_package(pkg).items()
             if any(t.split(".")[0] == "fcfca_lab" for t in targets)}
    assert not users
    # ...and the experiment package really does use the packages below (the rule is
    # not vacuous)
    exp = set().union(*_imports_of_package("fcfca_lab").values())
    assert any(t.startswith("sitl_harness.") for t in exp)
    assert any(t.startswith("fcfca_uav.companion.") for t in exp)
    assert any(t.startswith("fcfca_uav.core") for t in exp)


def test_fcfca_uav_imports_no_other_package():
    used = {t.split(".")[0] for targets in _imports_of_package("fcfca_uav").values()
            for t in targets}
    assert used == {"fcfca_uav"}


#: the package each layer lives in
PACKAGE_OF_LAYER = {"core": "fcfca_uav", "mavlink": "fcfca_uav", "companion": "fcfca_uav",
                    "inputs": "fcfca_uav", "root": "fcfca_uav",
                    "ground_station": "ground_station", "sitl_harness": "sitl_harness",
                    "experiment": "fcfca_lab"}


def test_the_layer_table_allows_nothing_the_package_table_forbids():
    for layer, allowed in MAY_IMPORT.items():
        pkg = PACKAGE_OF_LAYER[layer]
        for other in allowed:
            assert PACKAGE_OF_LAYER[other] in PACKAGE_MAY_IMPORT[pkg], (layer, other)
    for prefix, layer in LAYER_OF:
        assert prefix.split(".")[0] == PACKAGE_OF_LAYER[layer], prefix


def test_every_installed_package_has_rules():
    """The packages pyproject installs, the top-level packages of the tree and the
    packages these rules know are the same set: a new package cannot slip past them."""
    text = (REPO / "pyproject.toml").read_text()
    include = re.search(r"^include\s*=\s*\[(.*?)\]", text, re.M | re.S).group(1)
    installed = {n.strip().strip('"').rstrip("*") for n in include.split(",") if n.strip()}
    on_disk = {p.parent.name for p in REPO.glob("*/__init__.py")}
    assert installed == on_disk == set(PACKAGES) == set(PACKAGE_MAY_IMPORT)


# --- the checker itself catches what it claims to catch ------------------------------

_BAD_TREE = {
    "fcfca_uav/__init__.py": "",
    "fcfca_uav/core/__init__.py": "",
    "fcfca_uav/core/forecast.py": "import time\nimport socket\nfrom pymavlink import mavutil\n",
    "fcfca_uav/core/other.py": "import numpy\nimport rich\nfrom . import forecast\n",
    "fcfca_uav/mavlink/__init__.py": "",
    "fcfca_uav/mavlink/codec.py": "from ..companion import daemon\nimport pymavlink\n",
    "fcfca_uav/companion/__init__.py": "",
    "fcfca_uav/companion/daemon.py": "from fcfca_lab.scenario import runner\n",
    "fcfca_uav/companion/links.py": "def f():\n    import sitl_harness.link\n",
    "fcfca_lab/__init__.py": "",
    "fcfca_lab/cli.py": "from .scenario import runner\n",
    "fcfca_lab/scenario/__init__.py": "",
    "fcfca_lab/scenario/runner.py": "import sitl_harness.autopilot\nimport fcfca_uav.companion\n"
                                    "import ground_station.station\n",
    "ground_station/__init__.py": "",
    "ground_station/station.py": "def f():\n    from fcfca_uav.companion import daemon\n",
    "ground_station/plots.py": "import numpy\nfrom fcfca_lab.scenario import metrics\n",
    "sitl_harness/__init__.py": "",
    "sitl_harness/fleet.py": "from fcfca_lab import cli\n",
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
    assert "companion/daemon.py:1: companion imports fcfca_lab.scenario.runner" in text
    assert ("companion/daemon.py:1: package fcfca_uav imports fcfca_lab.scenario.runner "
            "(package fcfca_lab: fcfca_uav may import only fcfca_uav)") in text
    assert "companion/links.py:2: companion imports sitl_harness.link" in text
    assert "companion/links.py:2: package fcfca_uav imports sitl_harness.link" in text
    assert "ground_station/plots.py:2: package ground_station imports fcfca_lab.scenario" in text
    assert "ground_station/plots.py:2: ground_station imports fcfca_lab.scenario" in text
    assert "sitl_harness/fleet.py:1: package sitl_harness imports fcfca_lab.cli" in text
    assert "sitl_harness/fleet.py:1: sitl_harness imports fcfca_lab.cli" in text
    assert "ground_station/station.py:2: ground_station imports fcfca_uav.companion" in text
    assert "sitl_harness/autopilot.py:1: sitl_harness imports the FCFCA algorithm" in text
    assert "sitl_harness/autopilot.py:3: sitl_harness imports pymavlink" in text
    # allowed: numpy in core, relative import inside core, pymavlink in mavlink,
    # the experiment layer importing the simulator and the companion, a non-algorithm
    # core module in the simulator
    assert not any("other.py:1" in g or "other.py:3" in g for g in got)
    assert not any("codec.py:2" in g for g in got)
    assert not any("scenario/runner.py" in g for g in got)
    assert not any("fcfca_lab/cli.py" in g for g in got)
    assert not any("autopilot.py:2" in g for g in got)
    assert not any("plots.py:1" in g for g in got)
    assert len(got) == 16, text
