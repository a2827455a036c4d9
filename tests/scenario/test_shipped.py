"""The shipped scenario files: what the package carries, and the error when they are
missing (an installation without them, a checkout where fcfca_lab/data is no link)."""

from __future__ import annotations

import fnmatch
import re
from pathlib import Path

import pytest

from fcfca_lab.cli import main
from fcfca_lab.scenario import shipped
from fcfca_lab.scenario.faultmatrix import SIX_SCALED
from fcfca_lab.scenario.shipped import ShippedFileMissing, shipped_dir, shipped_file, shipped_files

REPO = Path(__file__).resolve().parents[2]


def test_every_scenario_file_of_the_tree_is_shipped_and_packaged():
    on_disk = sorted(p.relative_to(REPO / "scenarios").as_posix() for p in (REPO / "scenarios").rglob("*.toml"))
    assert on_disk and shipped_files() == on_disk
    # the wheel's package data (pyproject) matches every one of them
    text = (REPO / "pyproject.toml").read_text()
    globs = re.findall(r'"(data/[^"]+)"', re.search(r'^"fcfca_lab"\s*=\s*\[(.*?)\]', text, re.M).group(1))
    for name in on_disk:
        assert any(fnmatch.fnmatch(f"data/{name}", g) and g.count("/") == f"data/{name}".count("/")
                   for g in globs), name
    assert shipped_file(SIX_SCALED).read_bytes() == (REPO / "scenarios" / SIX_SCALED).read_bytes()


def test_a_name_outside_the_shipped_files_is_refused():
    with pytest.raises(ValueError, match="relative to the shipped"):
        shipped_file("../pyproject.toml")
    with pytest.raises(ShippedFileMissing, match="shipped file nope.toml: not found in"):
        shipped_file("nope.toml")


@pytest.fixture
def without_data(monkeypatch, tmp_path):
    """An installation without its scenario files: the package's data directory is empty."""
    monkeypatch.setattr(shipped, "shipped_dir", lambda: tmp_path / "data")
    return tmp_path / "data"


def test_the_fault_matrix_without_its_formation_file_exits_2_naming_it(without_data, capsys):
    assert main(["scenario", "faults", "--quick"]) == 2
    err = capsys.readouterr().err
    assert f"shipped file {SIX_SCALED}: not found in {without_data}" in err


def test_the_shipped_list_without_files_exits_2(without_data, capsys):
    assert main(["scenario", "shipped"]) == 2
    assert str(without_data) in capsys.readouterr().err


def test_the_shipped_list_prints_paths_that_load(capsys):
    assert main(["scenario", "shipped"]) == 0
    paths = capsys.readouterr().out.split()
    assert len(paths) == len(shipped_files())
    assert all(Path(p).is_file() and Path(p).is_relative_to(shipped_dir()) for p in paths)
    outfield = [p for p in paths if p.endswith("/formations/outfield_swap.toml")]
    assert len(outfield) == 1 and main(["plan", outfield[0]]) == 0
