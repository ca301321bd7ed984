"""A pose's ordinary reading hands its untrended fit to its Taubin-trend reading explicitly
(``base``), not through a module-level cache: readings of several poses may interleave (the
evidence reading, a caller keeping each pose's band reading for later) and each pose's fit is
still made once, with the values the fit made afresh gives."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust import informed, reading
from meshmark.core.robust.analysis import c_order, own
from meshmark.core.robust.cells import reader_of
from meshmark.core.robust.poses import pose_hypotheses, samples
from meshmark.testing import attacks
from meshmark.testing.shapes import blob


@pytest.fixture(scope="module")
def poses():
    """Two poses' samples of a Taubin-smoothed copy under an informed key."""
    mesh = blob(subdivisions=4, seed=3)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"\x07" * 32)
    copy = mesh.with_vertices(
        api.embed(analysis, key, owner_codeword(key.secret, "alice", 64)).vertices
    )
    mine = own(api.analyze(attacks.taubin_smooth(copy, 60)))
    faces = c_order(mine.mesh.faces)
    reader = reader_of(key)
    out = []
    for _, pose_u, area, signs in pose_hypotheses(mine, key, reader):
        u, f, a = samples(mine, key, pose_u, faces, area)
        out.append((u, f, a, signs))
        if len(out) == 2:
            break
    assert len(out) == 2
    return key, reader, out


def test_interleaved_readings_fit_each_pose_once_and_read_as_alone(poses, monkeypatch) -> None:
    key, reader, samples_ = poses
    monkeypatch.setattr(reading, "TAUBIN_TREND", True)
    alone = []
    for u, f, a, signs in samples_:
        soft, band = reading.read_pose_hypotheses(u, f, key, reader, a, signs)
        assert band is not None
        alone.append((soft, band()))
    made = []
    fit = informed._untrended

    def counted(*args, **kw):
        made.append(1)
        return fit(*args, **kw)

    monkeypatch.setattr(informed, "_untrended", counted)
    readings = [reading.read_pose_hypotheses(u, f, key, reader, a, s) for u, f, a, s in samples_]
    late = [(soft, band()) for soft, band in readings]  # each pose's band read after both
    assert len(made) == len(samples_)
    for (s0, b0), (s1, b1) in zip(alone, late, strict=True):
        np.testing.assert_array_equal(s0.z, s1.z)
        assert (b0 is None) == (b1 is None)
        if b0 is not None and b1 is not None:
            np.testing.assert_array_equal(b0.z, b1.z)
