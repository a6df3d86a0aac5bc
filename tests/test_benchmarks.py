"""The benchmarks in benchmarks/ print the figures the README and the issues quote: each must at
least parse (they are not run by the tests, which must stay fast; a slip in one went unnoticed)."""

from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parents[1] / "benchmarks").glob("*.py"))


@pytest.mark.parametrize("path", BENCHMARKS, ids=[p.name for p in BENCHMARKS])
def test_benchmark_parses(path):
    compile(path.read_text(), str(path), "exec")


def test_there_are_benchmarks():
    assert len(BENCHMARKS) >= 20
