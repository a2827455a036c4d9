from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def scenario_text():
    def read(name: str) -> str:
        return (SCENARIOS / name).read_text(encoding="utf-8")
    return read
