"""The smoothing trend's copy of the suspect's own pose is made once per analysis
(meshmark.core.robust.reading.smoothed_own), and reads exactly as a copy made per read."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api, kernels, robust
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust import reading
from meshmark.testing import attacks
from meshmark.testing.shapes import blob


@pytest.fixture(scope="module")
def keys_and_suspect():
    """Two keys of one model, and a re-posed, smoothed copy marked under the first (read in its
    own pose, through the smoothing trend)."""
    mesh = blob(subdivisions=4, seed=5)
    analysis = api.analyze(mesh)
    keys = [api.create_key(analysis, 64, secret=bytes([i]) * 32) for i in (1, 2)]
    marked = mesh.with_vertices(
        api.embed(analysis, keys[0], owner_codeword(keys[0].secret, "alice", 64)).vertices
    )
    suspect = attacks.random_rigid(attacks.laplacian_smooth(marked, 3), seed=4)
    return keys, suspect


def test_the_own_pose_is_smoothed_once_and_reads_as_before(keys_and_suspect, monkeypatch):
    keys, suspect = keys_and_suspect
    calls = []
    smooth = kernels.umbrella_smooth
    monkeypatch.setattr(kernels, "umbrella_smooth", lambda *a: calls.append(a[3]) or smooth(*a))

    def scores(analysis):
        out = []
        for key in keys:
            codewords = {o: owner_codeword(key.secret, o, 64) for o in ("alice", "bob")}
            found = robust.detect(analysis, key, codewords, 2)
            out.append({o: s.log10_false_alarm for o, s in found.items()})
        return out

    def made(lam: float) -> int:  # smoothings of the trend (lambda 0.03) or the Taubin step
        return sum(1 for x in calls if x == lam)

    cached = scores(api.analyze(suspect))
    n_cached = made(reading.TREND_LAMBDA), made(reading.TAUBIN_LAMBDA)
    monkeypatch.setattr(reading, "_own_smoothing", lambda *a, **k: None)
    calls.clear()
    per_read = scores(api.analyze(suspect))
    assert n_cached[0] == 1 < made(reading.TREND_LAMBDA)  # the trend paid off under several reads
    assert n_cached[1] <= 1 <= made(reading.TAUBIN_LAMBDA)  # the Taubin step: once at most
    assert cached == per_read  # bitwise
    assert cached[0]["alice"] < -6 < cached[1]["alice"]


def test_a_copy_is_kept_per_coordinates_and_faces(keys_and_suspect):
    _, suspect = keys_and_suspect
    analysis = api.analyze(suspect)
    u, faces = analysis.own_coordinates, np.ascontiguousarray(suspect.faces)
    first = reading.smoothed_own(analysis, u, faces)
    assert reading.smoothed_own(analysis, u, faces.copy()) is first  # equal faces: kept
    other = reading.smoothed_own(analysis, u.copy(), faces)
    assert other is not first
    np.testing.assert_array_equal(other[0], first[0])
    np.testing.assert_array_equal(
        first[0], kernels.umbrella_smooth(u, faces, reading.TREND_STEPS, reading.TREND_LAMBDA)
    )
