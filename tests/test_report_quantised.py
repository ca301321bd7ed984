"""An evidence report of a quantised copy reproduces the scan's figure: the scan read it with
rounding's per-cell variance (meshmark.core.robust.quantisation) and the report's re-read
(robust.read_cells, through pipeline/report/evidence.py) reads it the same way."""

from __future__ import annotations

import pytest

from meshmark.core import api
from meshmark.core.mesh import Mesh
from meshmark.core.robust import quantisation
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.report import write_report
from meshmark.pipeline.scan import scan_file_in_context
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing import attacks
from meshmark.testing.shapes import rounded_box


@pytest.mark.parametrize("bits", [7])
def test_a_quantised_copys_report_reproduces_the_scan(tmp_path, bits: int) -> None:
    settings = load_settings(home=tmp_path / "home", environ={})
    repo = open_repository(settings, create=True)
    try:
        for owner in ("alice", "bob"):
            repo.add_owner(owner, name=owner.title())
        model = tmp_path / "models" / "box.ply"
        mesh = rounded_box(subdivisions=4)
        write_ply_mesh(model, mesh.vertices, mesh.faces)
        issued = {r.owner_id: r for r in embed_file(model, ["alice", "bob"], tmp_path / "out",
                                                     settings=settings, repo=repo)}  # fmt: skip
        document = read_mesh(issued["bob"].output)
        q = attacks.quantise(Mesh.from_arrays(document.positions, document.faces), bits)
        path = tmp_path / "leaked" / "quantised.ply"
        write_ply_mesh(path, q.vertices, q.faces)
        assert quantisation.analysis_grid(api.analyze(read_mesh_as_mesh(path))) is not None
        result, context = scan_file_in_context(path, settings=settings, repo=repo)
        # the owner's mark is read whatever the verdict (the asset secret is random: at 7 bits
        # it may fall short of 1e-6), and the report re-reads the best candidate either way
        assert result.best is not None and result.best.owner_id == "bob"
        report = write_report(result, context, tmp_path / "quantised.html", mode="scan",
                              settings=settings, repo=repo)  # fmt: skip
        html = report.path.read_text(encoding="utf-8")
        assert "differs from the scan" not in html
    finally:
        repo.close()


def read_mesh_as_mesh(path) -> Mesh:
    document = read_mesh(path)
    return Mesh.from_arrays(document.positions, document.faces)
