"""bench/leaks/run.py's ``--modulation``: the option reaches every key the bench issues, through
the home's ``meshmark.toml`` as a user's setting would (bench/leaks/ANTIPODAL.md)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from meshmark.core import api
from meshmark.core.robust.informed import modulation_of
from meshmark.pipeline import embed as embed_module
from meshmark.pipeline.connect import open_repository
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import blob

RUN = Path(__file__).resolve().parents[1] / "bench" / "leaks" / "run.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_leaks_run", RUN)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("modulation", ["antipodal", "qim"])
def test_the_bench_keys_have_the_modulation_asked_for(tmp_path, monkeypatch, modulation) -> None:
    bench = _bench()
    issued: list = []
    create_key = api.create_key

    def recording(*args, **kwargs):
        key = create_key(*args, **kwargs)
        issued.append(key)
        return key

    monkeypatch.setattr(embed_module.api, "create_key", recording)
    settings = bench.bench_settings(tmp_path, 32, modulation)
    repo = open_repository(settings, create=True)
    try:
        repo.add_owner("o")
        mesh = blob(3, seed=1)
        source = tmp_path / "m.ply"
        write_ply_mesh(source, mesh.vertices, mesh.faces)
        embed_module.embed_file(source, ["o"], tmp_path / "out.ply", settings=settings, repo=repo)
    finally:
        repo.close()
    assert [modulation_of(k.params) for k in issued] == [modulation]
