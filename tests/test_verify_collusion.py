"""``verify`` scores the tested owner the way the scan does: also as one of several customers who
averaged their copies (the other issued owners explain part of the reading), so the average of
three copies verifies against a colluder, and never against the customer left out."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.scan import MATCH, NO_MATCH, scan_file, verify_file
from meshmark.plugins.formats import read_mesh, write_ply_mesh

OWNERS = ("alice", "bob", "carol", "dave")
AVERAGED = ("alice", "bob", "carol")


@pytest.fixture(scope="module")
def blend(tmp_path_factory: pytest.TempPathFactory, small_blob_mesh: Mesh):
    root = tmp_path_factory.mktemp("verify-collusion")
    settings = load_settings(home=root / "home", environ={})
    repo = open_repository(settings, create=True)
    for owner_id in OWNERS:
        repo.add_owner(owner_id, name=owner_id.title())
    model = root / "models" / "sculpture.ply"
    write_ply_mesh(model, small_blob_mesh.vertices, small_blob_mesh.faces)
    issued = {r.owner_id: r for r in embed_file(model, list(OWNERS), root / "out",
                                                 settings=settings, repo=repo)}  # fmt: skip
    copies = [read_mesh(issued[o].output) for o in AVERAGED]
    suspect = root / "leaked" / "blend.ply"
    write_ply_mesh(suspect, np.mean([c.positions for c in copies], axis=0), copies[0].faces)
    yield suspect, issued["alice"].asset_id, settings, repo
    repo.close()


def test_verify_names_the_colluder_the_scan_names_with_its_accomplices(blend) -> None:
    suspect, asset_id, settings, repo = blend
    scanned = scan_file(suspect, settings=settings, repo=repo)
    assert scanned.verdict == MATCH and scanned.best is not None
    named = scanned.best.owner_id
    assert named in AVERAGED
    verified = verify_file(suspect, asset_id, named, settings=settings, repo=repo)
    assert verified.verdict == MATCH
    assert verified.score.colluders and set(verified.score.colluders) <= set(OWNERS) - {named}
    # one pair tested instead of four: verify's probability is no larger than the scan's
    assert verified.score.log10_false_alarm <= scanned.best.score.log10_false_alarm + 1e-9


def test_verify_never_accuses_the_customer_left_out(blend) -> None:
    suspect, asset_id, settings, repo = blend
    left_out = verify_file(suspect, asset_id, "dave", settings=settings, repo=repo)
    assert left_out.verdict == NO_MATCH
    assert left_out.score.false_alarm_probability > 1e-2
