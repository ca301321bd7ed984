"""A start near an alignment the registration already refined and refused is not refined again
(core/registration/align.py, ``_refine_all``'s ``refused``)."""

from __future__ import annotations

import numpy as np

from meshmark.core.registration import align, build_reference, describe_suspect, icp
from meshmark.core.registration.features import VOXEL
from meshmark.testing import shapes


def _counting(monkeypatch):
    calls = []
    real = icp.refine

    def refine(*args, **kwargs):
        fit = real(*args, **kwargs)
        calls.append(fit)
        return fit

    monkeypatch.setattr(icp, "refine", refine)
    return calls


def test_a_start_near_a_refused_alignment_is_not_refined_again(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=2))  # matches nothing
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    h = VOXEL * reference.radius
    near = np.eye(4)
    near[:3, 3] = 0.5 * h  # half a voxel away: the same alignment
    calls = _counting(monkeypatch)
    fits: list = []
    refused: list = []
    align._refine_all(reference, suspect, [(np.eye(4), True), (near, True)], fits, probe, h,
                      refused=refused)  # fmt: skip
    assert fits == []
    assert len(calls) == 1 and np.isfinite(calls[0].rmse)  # it ran every stage, then refused
    assert len(refused) == 1
    # without the record of refusals both starts are refined, as before
    calls.clear()
    align._refine_all(reference, suspect, [(np.eye(4), True), (near, True)], [], probe, h)
    assert len(calls) == 2


def test_a_refinement_stopped_early_is_not_recorded(monkeypatch):
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=2))
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    h = VOXEL * reference.radius
    far = np.eye(4)
    far[:3, 3] = 50.0 * reference.radius  # lands on nothing: no pairs, stopped at once
    calls = _counting(monkeypatch)
    refused: list = []
    align._refine_all(reference, suspect, [(far, False)], [], probe, h, refused=refused)
    assert len(calls) == 1 and not np.isfinite(calls[0].rmse)
    assert refused == []


def test_a_refinement_reaching_a_known_alignment_stops_after_that_stage():
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=1))  # the asset itself
    start = icp.AxisMap(np.eye(3), np.ones(3), reference.centre, reference.centre)
    args = (reference.points, reference.normals, suspect.tree, suspect.sample.points,
            suspect.sample.normals, start, VOXEL * reference.radius, reference.radius, False)
    full = icp.refine(*args)
    assert np.isfinite(full.rmse) and full.coverage >= align.MIN_COVERAGE
    asked = []
    stopped = icp.refine(*args, known=lambda m: asked.append(m) or True)
    assert len(asked) == 1 and not np.isfinite(stopped.rmse) and not stopped.present.any()
    first = icp.first_stage(*args[:7], False)
    assert np.array_equal(asked[0].rotation, first.map.rotation)
    assert stopped.coverage == first.presence
    same = icp.refine(*args, known=lambda m: False)  # asked after stages 1 and 2, never known
    assert np.array_equal(same.present, full.present) and same.rmse == full.rmse
