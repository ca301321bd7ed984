"""An average of three customers' copies through ``meshmark scan --json --report``: the scan names
colluders (each with its own probability), never the fourth customer, and the report says why."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.plugins.formats import read_mesh, write_ply_mesh

OWNERS = (("alice", "Alice Archer"), ("bob", "Bob Builder"), ("carol", "Carol Carver"),
          ("dave", "Dave Digger"))  # fmt: skip
AVERAGED = ("alice", "bob", "carol")


@pytest.fixture(scope="module")
def averaged_scan(tmp_path_factory: pytest.TempPathFactory, small_blob_mesh: Mesh):
    """One asset issued to four customers; the vertex average of three copies, scanned by the
    CLI with a report."""
    root = tmp_path_factory.mktemp("collusion")
    settings = load_settings(home=root / "home", environ={})
    repo = open_repository(settings, create=True)
    for owner_id, name in OWNERS:
        repo.add_owner(owner_id, name=name)
    model = root / "models" / "sculpture.ply"
    write_ply_mesh(model, small_blob_mesh.vertices, small_blob_mesh.faces)
    issued = {r.owner_id: r for r in embed_file(model, [o for o, _ in OWNERS], root / "out",
                                                 settings=settings, repo=repo)}  # fmt: skip
    repo.close()
    copies = [read_mesh(issued[o].output) for o in AVERAGED]
    suspect = root / "leaked" / "blend.ply"
    write_ply_mesh(suspect, np.mean([c.positions for c in copies], axis=0), copies[0].faces)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(settings.home)
    report = root / "blend.html"
    done = subprocess.run(
        [sys.executable, "-m", "meshmark.pipeline.cli", "scan", str(suspect), "--json",
         "--report", str(report)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    return done, report


def test_the_scan_names_colluders_each_with_its_probability(averaged_scan) -> None:
    done, _ = averaged_scan
    assert done.returncode == 0, done.stderr  # a match: the contract's exit code
    document = json.loads(done.stdout)
    assert document["verdict"] == "match"
    named = {c["owner_id"]: c for c in document["named"]}
    assert named and set(named) <= set(AVERAGED)
    assert document["best"]["owner_id"] in named
    for c in named.values():
        assert c["verdict"] == "match" and c["false_alarm_probability"] <= 1e-6
    assert document["collusion"] == (len(named) > 1)
    dave = [c for c in document["candidates"] if c["owner_id"] == "dave"]
    assert all(c["verdict"] == "no_match" for c in dave)
    for field in ("asset_id", "owner_id", "bits_total", "bits_agree", "erasures",
                  "bit_accuracy", "false_alarm_probability", "verdict"):  # fmt: skip
        assert field in document["best"]


def verdict_sentence_count(html: str) -> int:
    found = re.search(r'<p class="verdict [a-z_]+" id="verdict">(.*?)</p>', html, re.S)
    assert found is not None
    return found.group(1).count("probability that this is a false accusation")


def test_the_report_says_why_each_named_customer_is_implicated(averaged_scan) -> None:
    done, report = averaged_scan
    document = json.loads(done.stdout)
    html = report.read_text(encoding="utf-8")
    named = [c["owner_id"] for c in document["named"]]
    names = dict(OWNERS)
    assert "Dave Digger" not in html and not re.search(r"\bdave\b", html)
    if len(named) > 1:
        assert "is an average (a blend) of copies" in html
        assert verdict_sentence_count(html) == len(named)
    if len(named) > 1 or any(c["colluding_with"] for c in document["named"]):
        section = html[html.index('id="collusion"'):html.index("<h2>The figures</h2>")]
        for owner in named:
            assert names[owner] in section
        assert section.count("the chance that naming this customer is a false accusation") == len(
            named
        )
    for owner_id, name in OWNERS:
        if owner_id not in named:
            assert name not in html, owner_id


def test_named_owners_are_each_pair_once_and_collusion_needs_two() -> None:
    from pathlib import Path

    from meshmark.core.statistics import MatchScore
    from meshmark.pipeline.scan import MATCH, NO_MATCH, Candidate, ScanResult, _named

    def cand(owner: str, log_p: float, alignment: int | None = None, others=()) -> Candidate:
        s = MatchScore(64, 60, 0, 60 / 64, 10.0**log_p, log_p, tuple(others))
        return Candidate("a", owner, s, MATCH if log_p <= -6 else NO_MATCH, alignment)

    ranked = [cand("bob", -12, 0, ["carol"]), cand("bob", -9, 1), cand("carol", -8, 0, ["bob"]),
              cand("dave", -0.5)]  # fmt: skip
    named = _named(ranked)
    assert [(c.owner_id, c.alignment) for c in named] == [("bob", 0), ("carol", 0)]
    result = ScanResult(Path("f.ply"), "0" * 64, MATCH, ranked, 1, 3, named=named)
    document = result.to_dict()
    assert document["collusion"] is True
    assert [c["owner_id"] for c in document["named"]] == ["bob", "carol"]
    assert document["best"]["colluding_with"] == ["carol"]
    assert {"file", "verdict", "best", "candidates"} <= set(document)
    alone = ScanResult(Path("f.ply"), "0" * 64, MATCH, ranked[:2], 1, 3, named=named[:1])
    assert alone.to_dict()["collusion"] is False
