"""Informed reading (meshmark.core.informed) and the world-normal embedding move."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core import informed, robust, scheme
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import bit_accuracy
from meshmark.core.shapes import blob
from meshmark.plugins import attacks


def without(key: AssetKey, *fields: str) -> AssetKey:
    params = {k: v for k, v in key.params.items() if k not in fields}
    return AssetKey(key.secret, key.profile, key.n_bits, params)


@pytest.fixture(scope="module")
def marked():
    mesh = blob(subdivisions=4)
    analysis = scheme.analyze(mesh)
    key = scheme.create_key(analysis, 64, secret=bytes(range(32)))
    bits = owner_codeword(key.secret, "alice", 64)
    V = scheme.embed(analysis, key, bits).vertices
    return mesh, analysis, key, bits, mesh.with_vertices(V)


def test_new_keys_carry_the_original_offsets(marked) -> None:
    mesh, analysis, key, _, _ = marked
    S0 = informed.original_offsets(key.params)
    assert S0 is not None and len(S0) == len(robust._table(key)[0])
    assert "move" not in key.params  # the world-normal move is opt-in
    plan = robust.embedding_plan(analysis, key)
    np.testing.assert_allclose(S0, plan.S0, rtol=0, atol=1e-6)  # float32 of what the plan reads
    assert informed.original_offsets(without(key, informed.OFFSETS_FIELD).params) is None


def test_an_unattacked_copy_sits_on_its_bits_hypothesis(marked) -> None:
    _, analysis, key, bits, copy = marked
    plan = robust.embedding_plan(analysis, key)
    reader = robust._reader(key)
    u = robust.stored_pose(key).coordinates(copy.vertices)
    _, S = robust._statistics(u, plan.faces, robust._sample_area(u, plan.faces), reader.cells)
    step = float(key.params["qim_step"])
    t0, t1 = informed.hypotheses(reader.offsets, reader.dither, step, key.params["compensation"])
    t = np.where(bits[reader.table_bits], t1, t0)
    assert np.median(np.abs(S - t)) < 0.05 * step
    assert np.all(np.abs(t1 - t0) == pytest.approx(key.params["compensation"] * step / 2))


def test_unattacked_reads_every_bit_informed_and_blind(marked) -> None:
    _, _, key, bits, copy = marked
    a = scheme.analyze(copy)
    for k in (key, without(key, informed.OFFSETS_FIELD)):
        soft = scheme.extract(a, k)
        assert bit_accuracy(bits, soft.bits, soft.erased) == 1.0


def test_informed_reading_outreads_blind_under_noise(marked) -> None:
    _, _, key, bits, copy = marked
    blind_key = without(key, informed.OFFSETS_FIELD)
    gain = []
    for seed in range(3):
        a = scheme.analyze(attacks.add_noise(copy, 0.01, seed=seed))
        acc = [bit_accuracy(bits, s.bits, s.erased)
               for s in (scheme.extract(a, key), scheme.extract(a, blind_key))]  # fmt: skip
        gain.append(acc[0] - acc[1])
    assert np.mean(gain) > 0.1


def test_the_world_normal_move_is_opt_in_and_moves_along_the_world_normal(marked) -> None:
    _, analysis, key, bits, copy = marked
    normals = robust._reader(key).cells.normals
    pose = robust.stored_pose(key)
    np.testing.assert_array_equal(robust.move_directions(key, normals, pose), normals)
    world = scheme.create_key(analysis, 64, secret=key.secret, params={"move": "world-normal"})
    assert world.params["move"] == robust.WORLD_NORMAL
    g = robust.move_directions(world, normals, pose)
    np.testing.assert_allclose(np.sum(g * normals, axis=1), 1.0)  # a unit shift moves S by one
    # in the world, the move is along the surface normal: F^-1 g is parallel to F^T n
    world_move = g @ np.linalg.inv(pose.frame).T
    world_normal = normals @ pose.frame
    cos = np.sum(world_move * world_normal, axis=1) / (
        np.linalg.norm(world_move, axis=1) * np.linalg.norm(world_normal, axis=1)
    )
    np.testing.assert_allclose(np.abs(cos), 1.0, atol=1e-9)
    V = scheme.embed(analysis, world, bits).vertices
    assert not np.allclose(V, copy.vertices)  # the field changes how the copy is made
    soft = scheme.extract(scheme.analyze(copy.with_vertices(V)), world)
    assert bit_accuracy(bits, soft.bits, soft.erased) == 1.0


def test_innocent_codewords_on_attacked_informed_readings_are_calibrated(marked) -> None:
    """Wrong owners on a noisy copy, on a smoothed-looking (quantised) copy and on two owners'
    averaged copies: the informed reading's p-values stay valid (tests/test_calibration.py
    covers the unattacked and unmarked draws with informed keys)."""
    mesh, analysis, key, bits, copy = marked
    bob = scheme.embed(analysis, key, owner_codeword(key.secret, "bob", 64)).vertices
    suspects = [
        attacks.add_noise(copy, 0.01, seed=11),
        attacks.add_noise(copy, 0.02, seed=12),
        mesh.with_vertices(0.5 * (copy.vertices + bob)),
    ]
    rng = np.random.default_rng(7)
    p = []
    for suspect in suspects:
        codewords = {f"w{i}": rng.random(64) < 0.5 for i in range(400)}
        scores = scheme.detect(scheme.analyze(suspect), key, codewords, n_candidates=1)
        p.extend(s.false_alarm_probability for s in scores.values())
    p = np.array(p)
    assert p.min() > 1e-6
    for level in (0.1, 0.01):
        assert np.count_nonzero(p <= level) <= binom.ppf(1 - 1e-4, len(p), level)
