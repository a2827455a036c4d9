"""fcfca-uav installed as a user installs it (a wheel built from a copy of the tree, not
editable), run from a directory outside any checkout: ``fcfca plan`` and a short
``fcfca scenario run`` find their shipped files inside the installed package and
import nothing from the checkout.

The new virtual environment gets its dependencies from the test's own environment
(a ``.pth`` line naming its site-packages: that directory's own ``.pth`` files, the
checkout's editable finder among them, are not run), so the install is ``--no-deps``
and needs no index.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]


def _copy_tree(dst: Path) -> None:
    """The checkout's files as git sees them (tracked and new, not ignored), symlinks kept."""
    names = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, names):
        src = REPO / name
        if not (src.exists() or src.is_symlink()):
            continue                     # deleted in the working tree
        out = dst / name
        out.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            os.symlink(os.readlink(src), out)
        else:
            shutil.copy2(src, out)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("installed")
    src = base / "src"
    _copy_tree(src)
    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "deps_from_test_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                        str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    shutil.rmtree(src)                   # nothing may be read from the tree it was built from
    work = base / "elsewhere"
    work.mkdir()
    return env_dir, work


def _run(env_dir: Path, work: Path, *argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(env_dir / "bin" / argv[0]), *argv[1:]], cwd=work, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_the_installed_packages_come_from_the_install(installed):
    env_dir, work = installed
    r = _run(env_dir, work, "python", "-c",
             "import fcfca_lab, fcfca_uav, sitl_harness, ground_station\n"
             "from fcfca_lab.scenario.shipped import shipped_file\n"
             "for m in (fcfca_lab, fcfca_uav, sitl_harness, ground_station): print(m.__file__)\n"
             "print(shipped_file('formations/companion_six_scaled.toml'))")
    assert r.returncode == 0, r.stderr
    paths = r.stdout.split()
    assert len(paths) == 5
    for p in paths:
        assert Path(p).resolve().is_relative_to(env_dir.resolve()), p
        assert not Path(p).resolve().is_relative_to(REPO), p


def test_plan_and_a_short_scenario_run_from_outside_the_checkout(installed):
    env_dir, work = installed
    r = _run(env_dir, work, "fcfca", "scenario", "shipped")
    assert r.returncode == 0, r.stderr
    shipped = {p.split("/fcfca_lab/data/", 1)[1]: p for p in r.stdout.split()}
    assert "formations/outfield_swap.toml" in shipped and "outfield_swap.toml" in shipped
    assert all(Path(p).resolve().is_relative_to(env_dir.resolve()) for p in shipped.values())

    r = _run(env_dir, work, "fcfca", "plan", shipped["formations/outfield_swap.toml"], "--json")
    assert r.returncode == 0, r.stderr
    plan = json.loads(r.stdout)
    assert plan["status"] == "ok" and plan["collisions"] == [[0, 1]]
    assert plan["transition_clearance_m"]["0-1"] >= 26.0

    r = _run(env_dir, work, "fcfca", "scenario", "run", shipped["outfield_swap.toml"], "--duration", "60", "--json")
    assert r.returncode == 0, r.stderr
    run = json.loads(r.stdout)
    assert run["scenario"] == "two-UAV outfield swap (paper IV.B)"
    assert run["breaches"] == [] and run["min_distance_m"] > 26.0
    assert run["formed"] and 20.0 < run["forming_time_s"] < 40.0, run
    assert not any(work.iterdir()), list(work.iterdir())      # it wrote nothing where it ran

    r = _run(env_dir, work, "fcfca", "scenario", "run", "outfield_swap.toml")
    assert r.returncode == 2 and "outfield_swap.toml" in r.stderr      # a name is not a path
