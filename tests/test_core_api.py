"""The default profile as a specification: bits come back, invariances hold, keys stay secret."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import snr_db
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

N_BITS = 64
SNR_DB = 60.0


@pytest.fixture(scope="module")
def marked():
    mesh = blob(5, seed=11)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, N_BITS, target_snr_db=SNR_DB)
    bits = owner_codeword(key.secret, "alice", N_BITS)
    result = api.embed(analysis, key, bits, SNR_DB)
    return mesh, key, bits, mesh.with_vertices(result.vertices), result


def read_bits(mesh, key):
    return api.extract(api.analyze(mesh), key)


def test_embedding_meets_the_target_snr(marked):
    mesh, _, _, copy, result = marked
    assert result.snr_db >= SNR_DB
    assert snr_db(mesh.vertices, copy.vertices) == pytest.approx(result.snr_db)


def test_unattacked_marked_mesh_gives_back_every_bit(marked):
    _, key, bits, copy, _ = marked
    soft = read_bits(copy, key)
    assert not soft.erased.any()
    assert np.array_equal(soft.bits, bits)


def test_only_vertex_positions_change(marked):
    mesh, _, _, copy, _ = marked
    assert np.array_equal(mesh.faces, copy.faces)
    assert copy.vertices.shape == mesh.vertices.shape


@pytest.mark.parametrize(
    "transform",
    [
        pytest.param(
            lambda m: attacks.random_rigid(m, seed=3, scale=0.01), id="rotate-translate-shrink"
        ),
        pytest.param(
            lambda m: attacks.random_rigid(m, seed=4, scale=250.0), id="rotate-translate-grow"
        ),
        pytest.param(lambda m: attacks.shuffle_order(m, seed=5), id="reorder-vertices-and-faces"),
        pytest.param(
            lambda m: attacks.scale_axes(m, (0.5, 1.5, 2.0)), id="non-uniform-axis-scaling"
        ),
    ],
)
def test_extracted_bits_do_not_change_under_similarity_and_reordering(marked, transform):
    _, key, bits, copy, _ = marked
    soft = read_bits(transform(copy), key)
    assert np.array_equal(soft.bits, bits)


def test_scan_names_owner_after_30_percent_simplification_and_light_noise(marked):
    _, key, bits, copy, _ = marked
    leaked = attacks.simplify(attacks.add_noise(copy, 0.002, seed=1), 0.3)
    others = {f"o{i}": owner_codeword(key.secret, f"o{i}", N_BITS) for i in range(20)}
    scores = api.detect(api.analyze(leaked), key, {"alice": bits, **others}, 21)
    assert scores["alice"].false_alarm_probability <= 1e-6
    assert all(s.false_alarm_probability > 1e-6 for o, s in scores.items() if o != "alice")


def test_scan_names_owner_after_cropping_half_the_model(marked):
    _, key, bits, copy, _ = marked
    scores = api.detect(api.analyze(attacks.crop(copy, 0.5)), key, {"alice": bits}, 1)
    assert scores["alice"].false_alarm_probability <= 1e-6


def test_unmarked_model_gives_no_match(marked):
    mesh, key, bits, _, _ = marked
    scores = api.detect(api.analyze(mesh), key, {"alice": bits}, 1)
    assert scores["alice"].false_alarm_probability > 1e-6


def test_a_different_key_reads_nothing(marked):
    _, key, bits, copy, _ = marked
    analysis = api.analyze(copy)
    other = api.create_key(api.analyze(blob(5, seed=11)), N_BITS, target_snr_db=SNR_DB)
    scores = api.detect(
        analysis, other, {"alice": owner_codeword(other.secret, "alice", N_BITS)}, 1
    )
    assert scores["alice"].false_alarm_probability > 1e-6


def test_key_round_trips_and_never_shows_its_secret(marked):
    _, key, _, _, _ = marked
    again = AssetKey.from_bytes(key.to_bytes())
    assert again == key
    assert key.secret.hex() not in repr(key)
    assert "secret" not in repr(key)


def test_key_creation_is_deterministic_given_the_secret():
    mesh = blob(4, seed=2)
    analysis = api.analyze(mesh)
    a = api.create_key(analysis, 32, secret=b"s" * 32, target_snr_db=55.0)
    b = api.create_key(analysis, 32, secret=b"s" * 32, target_snr_db=55.0)
    assert a.to_bytes() == b.to_bytes()


def test_a_perfect_sphere_with_no_stable_pose_is_still_marked_and_read():
    """Equal principal variances leave the pose free to turn: the mark must not try to restore it
    (which would rotate the whole model) and must still meet the SNR and read back."""
    from meshmark.testing.shapes import icosphere

    mesh = icosphere(4)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, target_snr_db=SNR_DB)
    bits = owner_codeword(key.secret, "alice", 32)
    result = api.embed(analysis, key, bits, SNR_DB)
    assert result.snr_db >= SNR_DB
    assert np.array_equal(read_bits(mesh.with_vertices(result.vertices), key).bits, bits)


def test_only_ambiguous_axis_signs_are_tried_and_the_correction_counts_what_is_tried():
    from meshmark.core import robust
    from meshmark.core.canonical import CanonicalPose, ambiguous_sign_patterns

    sure = CanonicalPose(np.zeros(3), np.eye(3), np.ones(3), np.array([0.9, 0.8, 0.7]))
    unsure_one = CanonicalPose(np.zeros(3), np.eye(3), np.ones(3), np.array([0.9, 0.01, 0.7]))
    assert len(ambiguous_sign_patterns(sure)) == 1
    assert len(ambiguous_sign_patterns(unsure_one)) == 2
    analysis = api.analyze(blob(4, seed=5))
    key = api.create_key(analysis, 16, target_snr_db=55.0)
    assert len(list(robust.pose_hypotheses(analysis, key))) <= robust.pose_count(analysis)


def test_every_profile_is_reached_through_the_interface_by_name():
    from meshmark.core import paper, robust
    from meshmark.core.errors import MeshmarkError

    assert {"robust": robust, "paper": paper} == api.PROFILES
    analysis = api.analyze(blob(3, seed=1))
    assert analysis.profile == "robust" == api.DEFAULT_PROFILE
    with pytest.raises(MeshmarkError, match="unknown profile 'nope'"):
        api.analyze(analysis.mesh, "nope")
    stray = AssetKey(b"k" * 32, "nope", 8, {})
    with pytest.raises(MeshmarkError, match="unknown profile 'nope'"):
        api.extract(analysis, stray)
    paper_key = AssetKey(b"k" * 32, "paper", 8, {})
    with pytest.raises(MeshmarkError, match="robust-profile analysis cannot be read as a paper"):
        api.extract(analysis, paper_key)
