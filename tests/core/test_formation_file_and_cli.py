import json
import subprocess
import sys
from pathlib import Path

import pytest

from fcfca_uav.core import ParameterError
from fcfca_uav.core.formation_file import parse_formation

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "scenarios" / "formations"


def run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "fcfca_lab.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


GOOD = (SCEN / "outfield_swap.toml").read_text()


def test_shipped_paper_cases_parse():
    six = parse_formation((SCEN / "six_missile_swap.toml").read_text())
    assert six.ids == (1, 2, 3, 4, 5, 6)
    assert six.params.corridor_m == 3000.0
    out = parse_formation(GOOD)
    assert out.params.d_s_ij_m[0, 1] == 26.0


def line_of(text, needle, nth=0):
    hits = [no for no, ln in enumerate(text.splitlines(), start=1) if ln.strip().startswith(needle)]
    return hits[nth]


@pytest.mark.parametrize("edit, key, needle, nth", [
    (("k_qp = 0.4", "k_qp = 60.0"), "params.k_qp", "k_qp =", 0),
    (("mu_m = 60.0", "mu_m = 30.0"), "params.mu_m", "mu_m =", 0),
    (("d_s_m = 26.0", "d_s_m = 26.0\nbogus = 1"), "params.bogus", "bogus =", 0),
    (("id = 1\n", "id = 1\nspeed = 3\n"), "vehicle[1].speed", "speed =", 0),
    (("target_m = [100.0, 0.0]", "target_m = [100.0]"), "vehicle[1].target_m", "target_m =", 1),
    (("id = 1\n", "id = 0\n"), "vehicle[1].id", "id =", 1),
])
def test_bad_files_name_the_key_and_the_line(edit, key, needle, nth):
    text = GOOD.replace(*edit)
    assert text != GOOD
    with pytest.raises(ParameterError) as ei:
        parse_formation(text)
    assert ei.value.key.startswith(key)
    assert ei.value.line == line_of(text, needle, nth)


def test_toml_syntax_error_reports_its_line():
    text = GOOD.replace("k_c = 1.0", "k_c = = 1.0")
    with pytest.raises(ParameterError) as ei:
        parse_formation(text)
    assert ei.value.line == line_of(text, "k_c =")


def test_plan_json_has_the_documented_keys_and_numbers():
    r = run("plan", str(SCEN / "outfield_swap.toml"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["status"] == "ok"
    assert d["collisions"] == [[0, 1]]
    assert d["transition_m"]["0"] == [0.0, 0.0]
    assert d["transition_m"]["1"][0] == 0.0 and d["transition_m"]["1"][1] == pytest.approx(76.93, abs=0.01)
    assert d["group_cost_m"] == pytest.approx(254.47, abs=0.01)
    assert d["min_clearance_m"]["0-1"] == pytest.approx(26.0, abs=0.01)


def test_plan_text_for_six_missiles_shows_the_cascade():
    r = run("plan", str(SCEN / "six_missile_swap.toml"))
    assert r.returncode == 0, r.stderr
    assert "forecast collisions: FC2,5" in r.stdout
    assert "vehicle 2: (0.0, 1710.7)" in r.stdout and "vehicle 3: (0.0, 1710.7)" in r.stdout
    assert "vehicle 6: (0.0, 1710.7)" in r.stdout and "vehicle 5: (0.0, 0.0)  (stays)" in r.stdout
    assert "status: ok" in r.stdout


def test_bad_file_exits_2_with_key_and_line(tmp_path):
    f = tmp_path / "bad.toml"
    text = GOOD.replace("k_qp = 0.4", "k_qp = 60.0")
    f.write_text(text)
    r = run("plan", str(f), "--json")
    assert r.returncode == 2
    assert f"params.k_qp (line {line_of(text, 'k_qp =')})" in r.stderr and "(0, 1)" in r.stderr
    assert r.stdout == ""


def test_infeasible_exits_1_with_status(tmp_path):
    f = tmp_path / "narrow.toml"
    f.write_text((SCEN / "six_missile_swap.toml").read_text().replace("corridor_width_m = 6000.0",
                                                                      "corridor_width_m = 3000.0"))
    r = run("plan", str(f), "--json")
    assert r.returncode == 1
    d = json.loads(r.stdout)
    assert d["status"] == "infeasible" and d["reason"]
    assert all(v == [0.0, 0.0] for v in d["transition_m"].values())


def test_missing_file_exits_2():
    r = run("plan", "/nonexistent/formation.toml")
    assert r.returncode == 2 and "cannot read" in r.stderr
