"""Issue 12, finding 9: --snr and --bits are checked against stated ranges before any work."""

from __future__ import annotations

from pathlib import Path

import pytest
from meshfiles import bumpy_sphere, ply_bytes

from meshmark.core.errors import MeshmarkError
from meshmark.pipeline.config import (
    MAX_N_BITS,
    MAX_SNR_DB,
    MIN_N_BITS,
    MIN_SNR_DB,
    ConfigError,
    load_settings,
)
from meshmark.pipeline.embed import embed_file


@pytest.fixture
def model(tmp_path: Path) -> Path:
    V, F = bumpy_sphere(3)
    path = tmp_path / "in" / "m.ply"
    path.parent.mkdir()
    path.write_bytes(ply_bytes(V, F))
    return path


@pytest.mark.parametrize("snr", [float("inf"), 1e6, float("-inf"), -50.0, float("nan"), 0.0,
                                 MIN_SNR_DB - 0.5, MAX_SNR_DB + 0.5])
def test_out_of_range_snr_is_refused_and_records_nothing(tmp_path, model, settings, repo, snr):
    with pytest.raises(MeshmarkError, match="SNR"):
        embed_file(model, ["alice"], tmp_path / "out.ply", target_snr_db=snr,
                    settings=settings, repo=repo)
    assert repo.count_assets() == 0 and not (tmp_path / "out.ply").exists()


@pytest.mark.parametrize("bits", [-1, 0, MIN_N_BITS - 1, MAX_N_BITS + 1])
def test_out_of_range_bits_are_refused_and_register_nothing(tmp_path, model, settings, repo,
                                                            bits):
    with pytest.raises(MeshmarkError, match="bits"):
        embed_file(model, ["alice"], tmp_path / "out.ply", n_bits=bits, settings=settings,
                    repo=repo)
    assert repo.count_assets() == 0


def test_settings_refuse_the_same_ranges(tmp_path):
    (tmp_path / "meshmark.toml").write_text("target_snr_db = 1e6\n")
    with pytest.raises(ConfigError, match="SNR"):
        load_settings(home=tmp_path, environ={})
    with pytest.raises(ConfigError, match="bits"):
        load_settings(home=tmp_path / "x", environ={}, n_bits=MAX_N_BITS + 1)


def test_help_states_the_ranges(run_cli):
    text = " ".join(run_cli("embed", "--help").stdout.split())
    assert f"{MIN_SNR_DB:g}-{MAX_SNR_DB:g} dB" in text
    assert f"{MIN_N_BITS}-{MAX_N_BITS}" in text
