"""The scan's table says which reading each row is: a pair read blind and registered to its
original is two rows, which otherwise looked like the same (asset, owner) listed twice with two
different scores."""

from __future__ import annotations

from pathlib import Path

import pytest

from meshmark.core.statistics import MatchScore
from meshmark.pipeline.cli import common, marking
from meshmark.pipeline.scan import Candidate, ScanResult


def _candidate(agree: int, alignment: int | None) -> Candidate:
    score = MatchScore(64, agree, 0, agree / 64, 1.0, 0.0)
    return Candidate("a-0123456789ab", "acme", score, "no_match", alignment)


def test_each_row_names_its_reading(monkeypatch: pytest.MonkeyPatch) -> None:
    rows: list[tuple[str, ...]] = []

    def capture(title: str, columns, table_rows) -> None:
        rows.append(tuple(columns))
        rows.extend(tuple(str(v) for v in row) for row in table_rows)

    monkeypatch.setattr(marking, "table", capture)
    assert common.table is not capture  # the module's own reference is replaced, not common's
    result = ScanResult(Path("leak.ply"), "0" * 64, "no_match",
                        [_candidate(34, None), _candidate(39, 0)], pairs_tested=1)  # fmt: skip
    marking._scan_table(result)
    header, blind, registered = rows
    where = header.index("reading")
    assert (blind[where], registered[where]) == ("blind", "registered")
    assert blind[:2] == registered[:2] == ("a-0123456789ab", "acme")
