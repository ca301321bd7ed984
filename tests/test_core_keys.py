"""Robust keys already in registries read exactly as they did, whatever their generation; keys of
a layout or schema this meshmark does not know are refused with a reason.

The fixture (tests/data/robust_key_v0.npz, .json) was written by meshmark at 6edefd0, before keys
carried a schema number: a 32-bit key of ``blob(4, seed=23)`` at 55 dB as that revision serialised
it, the original, four suspects (the copy marked for "fixture-owner"; it moved rigidly and noised;
simplified 80 %; cropped 30 %), and what 6edefd0 read from each suspect under the key and under it
stripped to each earlier key generation: soft bits, the poses read, the owners' scores, and the
SHA-256 of the copy it embedded for "other-a".
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from meshmark.core import api, robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.robust.informed import MODULATION_SCHEMA
from meshmark.core.robust.layout import DISPLACEMENT_SCHEMA

DATA = Path(__file__).parent / "data"
SUSPECTS = ("marked", "noisy-moved", "simplified", "cropped")
# the fields each earlier generation of layout-5 keys lacked (cumulative)
GENERATIONS = {
    "current": set(),
    "no-fill-record": {"filled_area", "filled_fraction"},
    "no-sample-scale": {"filled_area", "filled_fraction", "sample_scale"},
    "no-compensation": {"filled_area", "filled_fraction", "sample_scale", "compensation"},
}


@pytest.fixture(scope="module")
def fixture():
    data = np.load(DATA / "robust_key_v0.npz")
    expected = json.loads((DATA / "robust_key_v0.json").read_text())
    key = AssetKey.from_bytes(data["key"].tobytes())
    original = Mesh(data["original"], data["faces"])
    suspects = {s: Mesh(data[f"{s}_vertices"], data[f"{s}_faces"]) for s in SUSPECTS}
    return key, original, suspects, expected


def _generation(key: AssetKey, name: str) -> AssetKey:
    drop = GENERATIONS[name]
    return AssetKey(key.secret, key.profile, key.n_bits,
                    {k: v for k, v in key.params.items() if k not in drop})  # fmt: skip


def test_the_fixture_predates_the_schema_number(fixture):
    key = fixture[0]
    assert "schema" not in key.params
    assert key.params["version"] == robust.LAYOUT


def test_a_new_key_carries_the_current_schema_and_every_field(fixture):
    _, original, _, _ = fixture
    key = api.create_key(api.analyze(original), 32, secret=b"s" * 32, target_snr_db=55.0)
    # the default modulation is antipodal: schema 5 (core/robust/informed.py)
    assert key.params["schema"] == MODULATION_SCHEMA
    assert key.params["displacement"] == "normal" and key.params["modulation"] == "antipodal"
    assert robust.read_key(key) is key
    assert {"compensation", "sample_scale", "filled_area", "filled_fraction",
            "cell_offsets", "noise_bias"} <= set(key.params)  # fmt: skip
    assert AssetKey.from_bytes(key.to_bytes()) == key
    # a QIM key, asked for, is schema 4's (the default normal displacement layout)
    qim = api.create_key(api.analyze(original), 32, secret=b"s" * 32, target_snr_db=55.0,
                         params={"modulation": "qim"})  # fmt: skip
    assert qim.params["schema"] == DISPLACEMENT_SCHEMA and "modulation" not in qim.params


@pytest.mark.parametrize("generation", list(GENERATIONS))
def test_an_old_key_is_upgraded_on_read_to_what_it_always_meant(fixture, generation):
    key = _generation(fixture[0], generation)
    upgraded = robust.read_key(key)
    assert upgraded.params["schema"] == robust.SCHEMA
    assert {k: v for k, v in upgraded.params.items() if k in key.params} == key.params
    absent = GENERATIONS[generation]
    assert ("filled_area" in absent) == (upgraded.params["filled_area"] is None)
    if "sample_scale" in absent:
        assert upgraded.params["sample_scale"] == 0.0
    if "compensation" in absent:
        assert upgraded.params["compensation"] == 1.0
    assert upgraded.params["cell_offsets"] is None  # every key before schema 3 reads blind


@pytest.mark.slow
@pytest.mark.parametrize("generation", list(GENERATIONS))
def test_an_old_key_reads_and_marks_exactly_as_before(fixture, generation):
    key, original, suspects, expected = fixture
    key, want = _generation(key, generation), expected[generation]
    codewords = {o: owner_codeword(key.secret, o, key.n_bits)
                 for o in ("fixture-owner", "other-a", "other-b")}  # fmt: skip
    for name, suspect in suspects.items():
        analysis = api.analyze(suspect)
        soft = api.extract(analysis, key)
        # floats to 1e-9: numpy's vectorised exp/log differ by an ulp or so between CPUs (AVX2
        # and AVX-512 builds of the same numpy); every decision below is compared exactly
        np.testing.assert_allclose(soft.z, want[name]["z"], rtol=1e-9, atol=1e-12, err_msg=name)
        assert soft.erased.tolist() == want[name]["erased"], name
        assert soft.carriers.tolist() == want[name]["carriers"], name
        assert [p for p, _ in robust.extract_all(analysis, key)] == want[name]["poses"], name
        # the fixture's scores are the single-owner score's (colluders=1); the default also
        # scores each owner as a colluder and gives the single leak half the budget, so it may
        # be at most log10(2) above it
        single = robust.detect(analysis, key, codewords, n_candidates=3, colluders=1)
        got = {o: s.log10_false_alarm for o, s in single.items()}
        assert got == pytest.approx(want[name]["log10_p"], rel=1e-9, abs=1e-12), name
        scores = api.detect(analysis, key, codewords, n_candidates=3)
        for owner, score in scores.items():
            assert score.log10_false_alarm <= got[owner] + np.log10(2.0) + 1e-9, (name, owner)
    result = api.embed(api.analyze(original), key, codewords["other-a"], target_snr_db=55.0)
    # the fixture keeps the copy's digest, which only a CPU with the same vector units as the
    # recording one reproduces (see above); the copy's SNR to 1e-9 dB and its reading back to
    # its owner say the old key marks as it did
    assert result.snr_db == pytest.approx(want["embed_snr_db"], rel=0, abs=1e-9)
    copy = api.analyze(original.with_vertices(result.vertices))
    read = api.detect(copy, key, codewords, n_candidates=3)
    assert read["other-a"].false_alarm_probability <= 1e-6
    assert min(read["fixture-owner"].false_alarm_probability,
               read["other-b"].false_alarm_probability) > 1e-2  # fmt: skip


def test_the_generations_differ_where_the_upgrade_must_keep_them_apart(fixture):
    """The fixture can tell a wrong default from the right one: each generation's readings differ
    from the next one's somewhere (poses skipped, split faces, compensation)."""
    expected = fixture[3]
    names = list(GENERATIONS)
    for newer, older in zip(names, names[1:], strict=False):
        assert expected[newer] != expected[older], (newer, older)


def test_a_key_of_an_unknown_layout_is_refused_with_a_reason(fixture):
    key, _, suspects, _ = fixture
    analysis = api.analyze(suspects["marked"])
    for layout, hint in ((99, "upgrade meshmark"), (4, "reads layout 5 only")):
        other = AssetKey(key.secret, key.profile, key.n_bits, {**key.params, "version": layout})
        with pytest.raises(MeshmarkError, match=f"layout {layout}.*{hint}"):
            api.extract(analysis, other)
        with pytest.raises(MeshmarkError, match=f"layout {layout}"):
            api.embed(analysis, other, np.zeros(key.n_bits, bool))


def test_the_retired_layout_4_key_is_refused_not_misread():
    data = np.load(DATA / "robust_layout4.npz")
    key = AssetKey.from_bytes(data["key"].tobytes())
    marked = Mesh(data["marked"], data["faces"])
    with pytest.raises(MeshmarkError, match="layout 4"):
        api.detect(api.analyze(marked), key, {"legacy-owner": np.zeros(key.n_bits, bool)})


def test_a_key_of_a_newer_schema_is_refused(fixture):
    key = fixture[0]
    newer = AssetKey(key.secret, key.profile, key.n_bits,
                     {**key.params, "schema": MODULATION_SCHEMA + 1})  # fmt: skip
    with pytest.raises(MeshmarkError, match="schema"):
        robust.read_key(newer)
