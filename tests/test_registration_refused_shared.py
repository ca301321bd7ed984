"""Refusals shared by the registrations of one reference on one suspect sample
(core/registration/align.py's ``Refusals``, pipeline/registered.py's ``Refusals``), and
``align.whitened``: what ``register``'s last step finds."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import registration
from meshmark.core.registration import align, build_reference, describe_suspect, icp
from meshmark.pipeline import registered
from meshmark.testing import shapes


def _counting(monkeypatch):
    calls = []
    real = icp.refine

    def refine(*args, **kwargs):
        calls.append(args[5])  # the start
        return real(*args, **kwargs)

    monkeypatch.setattr(icp, "refine", refine)
    return calls


def test_a_refusal_of_an_earlier_registration_stops_the_in_place_start(monkeypatch):
    """An earlier registration of this reference on this suspect refused an alignment that maps
    the reference where the in-place identity start does: that start is not refined."""
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    suspect = describe_suspect(shapes.blob(4, seed=2))  # matches nothing
    X = np.asarray(reference.points, np.float64)
    probe = X[:: max(1, len(X) // 100)]
    calls = _counting(monkeypatch)
    assert align.register_in_place(reference, suspect) == []
    alone = len(calls)
    assert alone == 2  # the identity and the spread-matched start
    refusals = align.Refusals(reference, suspect)
    refusals.images.append(icp.AxisMap.from_matrix(np.eye(4), reference.centre).apply(probe))
    calls.clear()
    assert align.register_in_place(reference, suspect, refusals=refusals) == []
    assert len(calls) < alone  # the identity start is that refusal found again (here the
    # spread-matched one too: the two blobs' spreads are alike)
    with pytest.raises(ValueError):  # another suspect's sample: not its refusals
        align.register(reference, describe_suspect(shapes.blob(4, seed=3)), refusals=refusals)


def test_a_scan_shares_refusals_only_between_registrations_of_the_same_sample(monkeypatch):
    """The whole suspect's descriptor registration and in-place last resort get one record, the
    smoothed copy's two another, a part's registration none."""
    reference = build_reference(shapes.blob(4, seed=1), seed=0)
    mesh = shapes.blob(4, seed=2)
    features, calm, piece = describe_suspect(mesh), object(), object()
    asked: list[tuple[str, object, object]] = []

    def recorder(name):
        def register(ref, suspect, **kw):
            asked.append((name, suspect, kw.get("refusals")))
            return []

        return register

    monkeypatch.setattr(registration, "register", recorder("register"))
    monkeypatch.setattr(align, "register_in_place", recorder("in_place"))
    monkeypatch.setattr(registered, "wants_smoothed", lambda *a: True)
    monkeypatch.setattr(registered, "smoothed_features", lambda *a: calm)
    monkeypatch.setattr(registered, "part_features", lambda *a: [piece])
    assert registered.hypotheses("a", reference.to_bytes(), mesh, features) == []
    assert [(n, s) for n, s, _ in asked] == [("register", features), ("register", calm),
                                             ("register", piece), ("in_place", features),
                                             ("in_place", calm)]  # fmt: skip
    whole, smooth, part, whole_again, smooth_again = (r for _, _, r in asked)
    assert whole is whole_again and smooth is smooth_again and whole is not smooth
    assert whole.suspect is features and smooth.suspect is calm and part is None


def test_whitened_is_what_register_finds_when_no_descriptor_hypothesis_registers(monkeypatch):
    from meshmark.testing.leak_attacks import make_leak

    original = shapes.blob(4, seed=3)
    reference = build_reference(original)
    features = describe_suspect(make_leak(original, "e", 0).mesh)  # stretched along its axes
    found = align.whitened(reference, features)
    assert found and all(a.model == "axes" for a in found)
    monkeypatch.setattr(align, "_candidates", lambda *a: [])  # no descriptor hypothesis
    last = align.register(reference, features)
    assert len(last) == len(found)
    assert all(np.array_equal(a.matrix, b.matrix) and a.rmse == b.rmse
               for a, b in zip(found, last, strict=True))  # fmt: skip
