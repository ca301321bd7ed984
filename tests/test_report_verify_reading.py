"""A verify report's re-read scores the owner among the same codewords verify did.

Verify scores its owner with every other issued owner as possible accomplices
(``scan.verify_owners``); the report re-read it alone, got another score, logged "the report's
reading of ... differs from the scan's score" on stderr and left the null plot out of the
evidence, for every verify of an asset issued to more than one owner."""

from __future__ import annotations

import logging

import pytest
from test_report import world  # noqa: F401 (fixture)

from meshmark.pipeline.report import write_report
from meshmark.pipeline.scan import verify_file_in_context


def test_a_verify_report_keeps_its_null_plot(
    world, tmp_path, caplog: pytest.LogCaptureFixture  # noqa: F811 (fixture)
) -> None:
    settings, repo = world["settings"], world["repo"]
    asset = world["result"].best.asset_id
    candidate, result, context = verify_file_in_context(
        world["leak"], asset, "bob", settings=settings, repo=repo
    )
    assert candidate.verdict == "match"
    path = tmp_path / "verify.html"
    with caplog.at_level(logging.WARNING, logger="meshmark.pipeline.report.evidence"):
        write_report(result, context, path, mode="verify", settings=settings, repo=repo)
    assert not [r for r in caplog.records if "differs" in r.getMessage()]
    html = path.read_text()
    assert "differs from the scan" not in html and "plot left out" not in html


def test_a_verify_report_of_an_owner_never_issued_a_copy_reads_as_verify_did(
    world, tmp_path, caplog: pytest.LogCaptureFixture  # noqa: F811 (fixture)
) -> None:
    settings, repo = world["settings"], world["repo"]
    repo.add_owner("dora-never-issued")
    asset = world["result"].best.asset_id
    _, result, context = verify_file_in_context(
        world["leak"], asset, "dora-never-issued", settings=settings, repo=repo
    )
    with caplog.at_level(logging.WARNING, logger="meshmark.pipeline.report.evidence"):
        write_report(result, context, tmp_path / "v.html", mode="verify", settings=settings,
                     repo=repo)  # fmt: skip
    assert not [r for r in caplog.records if "differs" in r.getMessage()]
