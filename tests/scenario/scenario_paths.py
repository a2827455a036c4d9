"""Paths of the shipped scenario files, for the scenario tests."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


def scenario_text(name: str) -> str:
    return (SCENARIOS / name).read_text(encoding="utf-8")
