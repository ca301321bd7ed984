"""Keys of robust layout 4 (issued before layout 5) still name their owners and issue copies.

The fixture (tests/data/robust_layout4.npz) was written by meshmark at layout 4 (revision
5b096be): ``blob(4, seed=11)`` marked for "legacy-owner" under a 32-bit key at 55 dB.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshmark.core import robust, scheme
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.testing.attacks import add_noise, random_rigid
from meshmark.testing.shapes import blob

FIXTURE = Path(__file__).parent / "data" / "robust_layout4.npz"


@pytest.fixture(scope="module")
def legacy():
    data = np.load(FIXTURE)
    key = AssetKey.from_bytes(data["key"].tobytes())
    marked = Mesh(data["marked"], data["faces"])
    return key, marked


def test_the_fixture_is_a_layout_4_key(legacy):
    key, _ = legacy
    assert key.params["version"] == robust.LAYOUT_4 != robust.VERSION
    assert "cell_normals" not in key.params


def test_a_copy_marked_under_layout_4_still_reads_every_bit(legacy):
    key, marked = legacy
    read = scheme.extract(scheme.analyze(marked), key)
    assert np.array_equal(read.bits, owner_codeword(key.secret, "legacy-owner", key.n_bits))


def test_its_owner_is_named_after_an_attack_and_others_are_not(legacy):
    key, marked = legacy
    suspect = scheme.analyze(add_noise(random_rigid(marked, seed=4, scale=1.7), 0.0005))
    owners = {o: owner_codeword(key.secret, o, key.n_bits) for o in ("legacy-owner", "x", "y")}
    scores = scheme.detect(suspect, key, owners, n_candidates=3)
    assert scores["legacy-owner"].false_alarm_probability <= 1e-6
    assert min(scores["x"].false_alarm_probability, scores["y"].false_alarm_probability) > 1e-3


def test_a_new_copy_of_a_layout_4_asset_is_marked_under_its_own_key(legacy):
    key, _ = legacy
    original = blob(4, seed=11)
    analysis = scheme.analyze(original)
    bits = owner_codeword(key.secret, "new-owner", key.n_bits)
    result = scheme.embed(analysis, key, bits, target_snr_db=55.0)
    assert result.snr_db >= 55.0
    read = scheme.extract(scheme.analyze(original.with_vertices(result.vertices)), key)
    assert np.array_equal(read.bits, bits)


def test_a_key_of_an_unknown_layout_is_refused_with_a_reason(legacy):
    key, marked = legacy
    future = AssetKey(key.secret, key.profile, key.n_bits, {**key.params, "version": 99})
    with pytest.raises(MeshmarkError, match="layout 99"):
        scheme.extract(scheme.analyze(marked), future)
