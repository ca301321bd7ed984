"""``embed --asset ID`` on a file other than the asset's original (issue: a silent untraceable
copy). A re-export of the same model is fine; another model is refused, nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, ply_bytes

from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.errors import EmbedError
from meshmark.testing.shapes import blob


def test_embed_with_the_asset_of_another_model_is_refused(
    tmp_path: Path, meshmark_home: Path
) -> None:
    settings = load_settings(home=meshmark_home, environ={}, n_bits=32)
    repo = open_repository(settings, create=True)
    try:
        repo.add_owner("alice")
        V, F = bumpy_sphere(4, seed=3)
        original = tmp_path / "original.ply"
        original.write_bytes(ply_bytes(V, F, binary=True))
        [first] = embed_file(original, ["alice"], tmp_path / "a.ply", settings=settings,
                             repo=repo)
        # The same model exported again (ASCII, other bytes): reusing its asset is fine.
        again = tmp_path / "reexport.ply"
        again.write_bytes(ply_bytes(V, F, binary=False))
        [second] = embed_file(again, ["alice"], tmp_path / "b.ply", asset_id=first.asset_id,
                              settings=settings, repo=repo)
        assert second.asset_id == first.asset_id
        other = blob(4, seed=11)
        stranger = tmp_path / "other.ply"
        stranger.write_bytes(ply_bytes(other.vertices, other.faces, binary=True))
        with pytest.raises(EmbedError, match="does not read back"):
            embed_file(stranger, ["alice"], tmp_path / "c.ply", asset_id=first.asset_id,
                       settings=settings, repo=repo)
        assert not (tmp_path / "c.ply").exists()
        assert len(repo.issues_for_owner("alice")) == 2
    finally:
        repo.close()
