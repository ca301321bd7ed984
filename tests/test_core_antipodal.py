"""Antipodal keys (schema 5, core/robust/informed.py): each cell moved a quarter step either way
of the original's offset, the copy scaled to the target SNR, and each cell's noise bias in the
key for the reader to fit; QIM keys are written as before."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core import api, robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import snr_db
from meshmark.core.robust import informed
from meshmark.core.robust.analysis import sample_area
from meshmark.core.robust.cells import statistics
from meshmark.core.robust.embedding import embedding_plan
from meshmark.testing import attacks
from meshmark.testing.shapes import blob, rounded_box

ANTIPODAL = {"modulation": "antipodal"}


@pytest.fixture(scope="module")
def marked():
    mesh = blob(subdivisions=4)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=bytes(range(32)), params=ANTIPODAL)
    bits = owner_codeword(key.secret, "alice", 64)
    V = api.embed(analysis, key, bits).vertices
    return mesh, analysis, key, bits, mesh.with_vertices(V)


def without_bias(key: AssetKey) -> AssetKey:
    return AssetKey(key.secret, key.profile, key.n_bits,
                    {k: v for k, v in key.params.items() if k != informed.BIAS_FIELD})  # fmt: skip


def test_an_antipodal_key_is_schema_5_and_a_qim_key_is_as_before(marked) -> None:
    _, analysis, key, _, _ = marked
    assert key.params["schema"] == informed.MODULATION_SCHEMA
    assert key.params["modulation"] == "antipodal"
    assert informed.stored_bias(key.params).shape == informed.original_offsets(key.params).shape
    assert robust.read_key(key) is key
    assert AssetKey.from_bytes(key.to_bytes()) == key
    assert api.create_key(analysis, 64, secret=bytes(range(32))) == key  # the default
    qim = api.create_key(analysis, 64, secret=bytes(range(32)), params={"modulation": "qim"})
    assert "modulation" not in qim.params and informed.BIAS_FIELD not in qim.params
    assert qim.params["schema"] == 4  # as every QIM key of the normal layout before
    newer = AssetKey(key.secret, key.profile, key.n_bits, {**key.params, "schema": 6})
    with pytest.raises(MeshmarkError, match="schema"):
        robust.read_key(newer)
    with pytest.raises(MeshmarkError, match="modulation"):
        api.create_key(analysis, 64, secret=bytes(range(32)), params={"modulation": "other"})


@pytest.mark.parametrize("mesh", [blob(4, seed=3), rounded_box(4)], ids=["blob", "rounded_box"])
def test_every_copy_meets_the_target_and_reads_every_bit(mesh) -> None:
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, secret=b"a" * 32, params=ANTIPODAL, target_snr_db=55.0)
    for owner in ("a", "b", "c"):
        code = owner_codeword(key.secret, owner, 32)
        V = api.embed(analysis, key, code, target_snr_db=55.0).vertices
        assert 55.0 <= snr_db(mesh.vertices, V) < 55.01  # scaled to the target, up or down
        marked = api.analyze(mesh.with_vertices(V))
        assert np.array_equal(api.extract(marked, key).z > 0, code)
        scores = api.detect(marked, key, {"owner": code, "other": ~code}, 2)
        assert scores["owner"].false_alarm_probability <= 1e-6
        assert scores["other"].false_alarm_probability > 1e-2


def test_each_cell_sits_a_quarter_step_from_the_original_on_its_bits_side(marked) -> None:
    _, analysis, key, bits, copy = marked
    plan = embedding_plan(analysis, key)
    reader = robust.reader_of(key)
    u = robust.stored_pose(key).coordinates(copy.vertices)
    W, S = statistics(u, plan.faces, sample_area(u, plan.faces), reader.cells)
    step = float(key.params["qim_step"])
    t0, t1 = informed.hypotheses(reader.offsets, reader.dither, step, 1.0, informed.ANTIPODAL)
    np.testing.assert_allclose(np.abs(t1 - t0), 0.5 * step, rtol=1e-9)
    target = np.where(bits[reader.table_bits], t1, t0)
    other = np.where(bits[reader.table_bits], t0, t1)
    read = (float(key.params["reference_cell_area"]) * float(key.params["min_cell_weight"]) <= W)
    assert np.mean(np.abs(S - target)[read] < np.abs(S - other)[read]) > 0.99


def test_the_stored_bias_is_how_noise_moves_the_cells(marked) -> None:
    """The key's bias (Gaussian noise, its own generator) predicts the mean shift that the
    benchmark's uniform noise of another level gives the unmarked original's cells."""
    mesh, analysis, key, _, _ = marked
    plan = embedding_plan(analysis, key)
    pose = robust.stored_pose(key)
    bias = informed.stored_bias(key.params)
    shift = np.zeros(len(bias))
    for seed in range(16):
        u = pose.coordinates(attacks.add_noise(mesh, 0.02, seed=100 + seed).vertices)
        shift += statistics(u, plan.faces, sample_area(u, plan.faces), plan.cells)[1] - plan.S0
    shift /= 16
    assert np.corrcoef(bias, shift)[0, 1] > 0.7
    # second order: the shift at 2 % over the bias at BIAS_LEVEL is the variance ratio
    ratio = float(np.sum(bias * shift) / np.sum(bias * bias))
    assert ratio == pytest.approx((0.02 / informed.BIAS_LEVEL) ** 2, rel=0.35)


def test_fitting_the_bias_reads_more_of_a_noisy_copy(marked) -> None:
    """Under 2 % noise the mean shift is a third of the cells' squared noise
    (bench/robustness/NOISE_GAP.md); removed, the owner's evidence rises on every draw here."""
    _, _, key, bits, copy = marked
    owner = {"alice": bits}
    gains = []
    for seed in range(3):
        suspect = api.analyze(attacks.add_noise(copy, 0.02, seed=40 + seed))
        with_ = api.detect(suspect, key, owner)["alice"].log10_false_alarm
        less = api.detect(suspect, without_bias(key), owner)["alice"].log10_false_alarm
        gains.append(less - with_)
    assert min(gains) > 0, gains


def test_innocent_codewords_on_antipodal_readings_are_calibrated(marked) -> None:
    """Wrong owners on the copy, on noisy copies (where the bias is fitted), on two owners'
    averaged copy and any codeword on the unmarked original: valid p-values (at most the
    1 - 1e-4 quantile of Binomial(N, level) draws at or below each level, none at 1e-6), as
    tests/test_calibration.py checks for the default keys."""
    mesh, analysis, key, bits, copy = marked
    bob = api.embed(analysis, key, owner_codeword(key.secret, "bob", 64)).vertices
    suspects = [
        copy,
        attacks.add_noise(copy, 0.01, seed=11),
        attacks.add_noise(copy, 0.02, seed=12),
        attacks.add_noise(copy, 0.03, seed=13),
        mesh.with_vertices(0.5 * (copy.vertices + bob)),
        mesh,
    ]
    rng = np.random.default_rng(20261225)
    p = []
    for suspect in suspects:
        codewords = {f"w{i}": rng.random(64) < 0.5 for i in range(300)}
        scores = api.detect(api.analyze(suspect), key, codewords, n_candidates=1)
        p.extend(s.false_alarm_probability for s in scores.values())
    p = np.array(p)
    assert len(p) >= 1000 and p.min() > 1e-6
    for level in (0.1, 0.01, 0.001):
        assert np.count_nonzero(p <= level) <= binom.ppf(1 - 1e-4, len(p), level)


def test_the_modulation_setting_names_the_profiles_modulations(tmp_path) -> None:
    """Settings spell out informed's modulations (so loading them does not import the robust
    profile): they must agree, and an unknown one is refused with its file named."""
    from meshmark.pipeline import config
    from meshmark.pipeline.errors import ConfigError

    assert config.MODULATIONS == informed.MODULATIONS
    assert config.DEFAULT_MODULATION == informed.DEFAULT
    assert config.load_settings(home=tmp_path, environ={}).modulation == informed.DEFAULT
    (tmp_path / "meshmark.toml").write_text('modulation = "qim"\n')
    assert config.load_settings(home=tmp_path, environ={}).modulation == "qim"
    (tmp_path / "meshmark.toml").write_text('modulation = "other"\n')
    with pytest.raises(ConfigError, match="modulation"):
        config.load_settings(home=tmp_path, environ={})


def test_the_bias_pairs_fall_with_the_mesh_within_the_budget(monkeypatch) -> None:
    """Up to BIAS_BUDGET vertex-pairs a mesh gets every pair (so its key is the one written
    before the budget), a larger one fewer, never none."""
    assert informed.bias_pairs(10_000) == informed.BIAS_PAIRS
    assert informed.bias_pairs(informed.BIAS_BUDGET // informed.BIAS_PAIRS) == informed.BIAS_PAIRS
    assert informed.bias_pairs(informed.BIAS_BUDGET // 4) == 4
    assert informed.bias_pairs(informed.BIAS_BUDGET // 4 + 1) == 3
    assert informed.bias_pairs(10**12) == 1
    mesh = blob(3, seed=5)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 16, secret=b"b" * 32, target_snr_db=50.0, params=ANTIPODAL)
    plan = embedding_plan(analysis, key)
    args = (analysis.mesh.vertices, plan.faces, robust.stored_pose(key), plan.cells, plan.S0)
    full = informed.noise_bias(*args, pairs=informed.BIAS_PAIRS)
    assert np.array_equal(informed.noise_bias(*args), full)
    assert np.array_equal(informed.stored_bias(key.params), full.astype("<f4"))
    monkeypatch.setattr(informed, "BIAS_BUDGET", 2 * len(mesh.vertices))
    assert np.array_equal(informed.noise_bias(*args), informed.noise_bias(*args, pairs=2))
    assert not np.array_equal(informed.noise_bias(*args), full)


def test_a_new_asset_is_keyed_with_the_settings_modulation(monkeypatch) -> None:
    """pipeline.embed's registration asks the robust profile for the settings' modulation."""
    from pathlib import Path

    from meshmark.pipeline import embed as embed_module

    asked: list = []

    def create_key(analysis, n_bits, target_snr_db, params=None):
        asked.append(params)
        raise RuntimeError("stop here")  # the registry is not needed to see what was asked

    monkeypatch.setattr(embed_module.api, "create_key", create_key)
    mesh = blob(3, seed=1)
    for modulation, profile, expected in (("qim", "robust", {"modulation": "qim"}),
                                          ("antipodal", "robust", {"modulation": "antipodal"}),
                                          ("qim", "paper", None)):  # fmt: skip
        with pytest.raises(RuntimeError, match="stop here"):
            embed_module._register(None, Path("m.ply"), "0" * 64, mesh, None, profile, 32, 55.0,
                                   modulation)  # fmt: skip
        assert asked[-1] == expected
