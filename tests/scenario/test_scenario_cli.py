import json

from fcfca_lab.cli import main

from scenario_paths import SCENARIOS

QUAD = str(SCENARIOS / "quad_column_swap.toml")


def test_run_prints_the_outcome_and_exits_0(capsys):
    assert main(["scenario", "run", QUAD]) == 0
    out = capsys.readouterr().out
    assert "forecast collisions: FC12, FC13, FC23" in out and "breaches of d_s: 0" in out and "formed after:" in out


def test_run_json_is_the_metrics(capsys):
    assert main(["scenario", "run", QUAD, "--json", "--seed", "3"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["seed"] == 3 and d["algorithm"] == "fcfca" and d["formed"] and d["breaches"] == []
    assert d["forecast_pairs"] == [[1, 2], [1, 3], [2, 3]]


def test_baseline_run_that_breaches_exits_1(capsys):
    assert main(["scenario", "run", QUAD, "--algorithm", "baseline"]) == 1
    assert "breaches of d_s: 0" not in capsys.readouterr().out


def test_bad_file_exits_2_naming_key_and_line(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text((SCENARIOS / "quad_column_swap.toml").read_text().replace("seed = 1", "seed = 1\nsede = 2"))
    assert main(["scenario", "run", str(f)]) == 2
    err = capsys.readouterr().err
    assert "sede (line" in err and "unknown key" in err


def test_missing_file_and_misplaced_speedup_exit_2(tmp_path, capsys):
    assert main(["scenario", "compare", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["scenario", "run", QUAD, "--speedup", "4"]) == 2
    assert "--speedup" in capsys.readouterr().err
    assert main(["scenario", "run", QUAD, "--swap", "1,9"]) == 2
    assert "unknown vehicle id 9" in capsys.readouterr().err


def test_compare_prints_the_table_and_writes_the_figure(tmp_path, capsys):
    png = tmp_path / "cmp.png"
    assert main(["scenario", "compare", QUAD, "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "forming time after the event" in out and "chain-effect" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_reports_breach_rate_and_worst_case(tmp_path, capsys):
    png = tmp_path / "h.png"
    assert main(["scenario", "sweep", QUAD, "--runs", "3", "--executor", "serial", "--no-progress",
                 "--duration", "18", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "breach rate" in out and "rerun: fcfca scenario run" in out
    assert png.exists()


def test_sweep_executor_keeps_its_old_name_and_is_not_the_flight_engine(capsys):
    from fcfca_lab.cli import build_parser

    ap = build_parser()
    for opt in ("--executor", "--engine"):
        args = ap.parse_args(["scenario", "sweep", QUAD, "--runs", "2", opt, "dask"])
        assert args.executor == "dask"
    # a flight engine's name is not a place for the runs to go
    try:
        ap.parse_args(["scenario", "sweep", QUAD, "--runs", "2", "--executor", "guidance"])
    except SystemExit as exc:
        assert exc.code == 2
    else:
        raise AssertionError("--executor guidance was accepted")
    assert "invalid choice: 'guidance'" in capsys.readouterr().err
