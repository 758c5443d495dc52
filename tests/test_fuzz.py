"""The quick tier of the fuzz suite (issue 17): 200 seeded mutations of every input flightrl reads.

20 cases in each family of `tests.fuzzing` (ROS1, ROS2 sqlite3 and MCAP bags, plain MCAP, extreme values
in a well-formed recording, telemetry CSV, DJI SRT, --profile YAML, datasets for the validator,
checkpoint files), seed ``SEED``: the same cases every run. Each must show no traceback, no hang,
nothing left at --out or beside it after a failure, one-line errors, and only datasets the validator
finds sound. A failure names the case; ``python tools/fuzz.py --family F --seed 1 --only N`` runs it again.
The long tier is ``tools/fuzz.py --cases 10000`` (README).
"""

from __future__ import annotations

import pytest

from tests import fuzzing

SEED = 1
CASES_PER_FAMILY = 20


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return fuzzing.Bases(tmp_path_factory.mktemp("fuzz-bases"))


def run_cases(family: str, indices: range, bases) -> None:
    failures = []
    for index in indices:
        outcome = fuzzing.run_case(family, SEED, index, bases, timeout_s=120)
        if not outcome.ok:
            failures.append(f"{family} #{index} ({outcome.mutation}): {outcome.failures[0][:1500]}")
    assert not failures, "\n\n".join(failures)


@pytest.mark.slow
@pytest.mark.parametrize("family", fuzzing.FAMILIES)
def test_quick_fuzz(family, bases):
    """The first half of each family's cases: about a minute in all on 2 cores."""
    run_cases(family, range(CASES_PER_FAMILY // 2), bases)


@pytest.mark.slow
@pytest.mark.parametrize("family", fuzzing.FAMILIES)
def test_quick_fuzz_second_half(family, bases):
    """The second half (the quick tier's 200 cases together): another minute or two."""
    run_cases(family, range(CASES_PER_FAMILY // 2, CASES_PER_FAMILY), bases)


def test_cases_are_reproducible(bases):
    """The same family, seed and index make the same mutation."""
    first = fuzzing.run_case("csv", SEED, 3, bases)
    again = fuzzing.run_case("csv", SEED, 3, bases)
    assert first.mutation == again.mutation and first.rc == again.rc


def test_the_oracle_catches_a_traceback_and_a_multi_line_error(tmp_path, monkeypatch):
    """A fuzzer that cannot fail proves nothing: a crash and a two-line error are both reported."""
    from flightrl.errors import SourceError
    from flightrl.ingest import pipeline

    outcome = fuzzing.Outcome("x", 0, 0, "none")

    def crash(*args, **kwargs):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(pipeline, "ingest", crash)
    (tmp_path / "out").mkdir()
    fuzzing.check_ingest(outcome, [str(tmp_path / "a.bag")], tmp_path / "out" / "ds")
    assert outcome.failures and outcome.failures[0].startswith("traceback: ZeroDivisionError")

    def two_lines(*args, **kwargs):
        print("stray line from a library", file=__import__("sys").stderr)
        raise SourceError("damaged")

    monkeypatch.setattr(pipeline, "ingest", two_lines)
    outcome = fuzzing.Outcome("x", 0, 0, "none")
    fuzzing.check_ingest(outcome, [str(tmp_path / "a.bag")], tmp_path / "out" / "ds")
    assert outcome.rc == 2 and outcome.failures == ["error is 2 lines, not one"]
