"""bench/paper/run.py's ``--modulation``: the option reaches the robust key each job issues (and
only the robust profile's), a side run's JSON / PNG are named after its ``--out``, and
``--salt`` gives other fixed keys while no salt keeps every earlier run's
(bench/paper/ANTIPODAL.md)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from meshmark.core import api
from meshmark.core.robust.informed import modulation_of
from meshmark.testing.shapes import blob

RUN = Path(__file__).resolve().parents[1] / "bench" / "paper" / "run.py"


def _bench():
    sys.path.insert(0, str(RUN.parents[1]))  # run.py imports bench/common.py
    spec = importlib.util.spec_from_file_location("bench_paper_run", RUN)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("modulation", ["antipodal", "qim"])
def test_the_job_key_has_the_modulation_asked_for(monkeypatch, modulation) -> None:
    bench = _bench()
    issued: list = []
    create_key = api.create_key

    def recording(*args, **kwargs):
        key = create_key(*args, **kwargs)
        issued.append(key)
        return key

    monkeypatch.setattr(api, "create_key", recording)
    monkeypatch.setattr(bench.common, "load_mesh", lambda name: blob(4, seed=3))
    job = bench.run_job("bunny", 64, "robust", ["none"], None, modulation)
    assert "error" not in job, job.get("error")
    assert [modulation_of(k.params) for k in issued] == [modulation]
    assert job["attacks"]["none"]["accuracy"] == 1.0


def test_the_params_are_the_robust_profiles_only() -> None:
    bench = _bench()
    assert bench.robust_params("robust", None, None) is None  # the product's default key
    assert bench.robust_params("robust", None, "antipodal") == {"modulation": "antipodal"}
    assert bench.robust_params("robust", "window", "qim") == {
        "displacement": "window",
        "modulation": "qim",
    }
    assert bench.robust_params("paper", "window", "antipodal") is None


def test_a_side_run_does_not_overwrite_the_main_runs_files(tmp_path) -> None:
    bench = _bench()
    main = bench.side_files(tmp_path / "RESULTS.md")
    assert main == (tmp_path / "results.json", tmp_path / "detection_ratio.png")
    side = bench.side_files(tmp_path / "RESULTS_X.md")
    assert side == (tmp_path / "RESULTS_X.json", tmp_path / "RESULTS_X.png")


def test_a_salt_gives_other_keys_and_none_the_keys_of_before() -> None:
    import hashlib

    bench = _bench()
    before = hashlib.sha256(b"meshmark bench/paper dragon 256 robust").digest()
    assert bench._secret("dragon", 256, "robust") == before
    assert bench._secret("dragon", 256, "robust", None) == before
    salted = {bench._secret("dragon", 256, "robust", salt) for salt in ("k2", "k3")}
    assert len(salted) == 2 and before not in salted
