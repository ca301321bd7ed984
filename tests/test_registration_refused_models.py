"""A similarity refusal does not bar a per-axis start near it (core/registration/align.py,
``_refine_all``'s ``refused``; bench/leaks/LEAKS_S12.md)."""

from __future__ import annotations

import numpy as np

from meshmark.core.registration import align, build_reference, describe_suspect, icp
from meshmark.core.registration.features import VOXEL
from meshmark.testing import shapes


def test_a_similarity_refusal_does_not_bar_a_per_axis_start(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=2))  # matches nothing
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    h = VOXEL * reference.radius
    calls = []
    real = icp.refine
    monkeypatch.setattr(icp, "refine", lambda *a, **k: calls.append(1) or real(*a, **k))
    image = icp.AxisMap.from_matrix(np.eye(4), reference.centre).apply(probe)
    align._refine_all(reference, suspect, [(np.eye(4), True)], [], probe, h,
                      refused=[(image, False)])  # fmt: skip
    assert len(calls) == 1  # refined: the similarity refusal says nothing of the stretch
    calls.clear()
    for axes in (True, False):  # a per-axis refusal bars both models' starts, as before
        align._refine_all(reference, suspect, [(np.eye(4), axes)], [], probe, h,
                          refused=[(image, True)])  # fmt: skip
    align._refine_all(reference, suspect, [(np.eye(4), False)], [], probe, h,
                      refused=[(image, False)])  # fmt: skip
    assert calls == []
