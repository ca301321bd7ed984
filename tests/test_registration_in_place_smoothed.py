"""The in-place last resort of pipeline.registered.readings registers a noisy suspect's smoothed
copy too, under the rule the main path uses (registered.wants_smoothed;
bench/paper/TABLE9_ORACLE.md)."""

from __future__ import annotations

import pytest

from meshmark.core import registration
from meshmark.core.registration import align
from meshmark.pipeline import registered
from meshmark.testing import attacks, shapes


@pytest.mark.parametrize("level", [0.0, 0.01])
def test_the_in_place_last_resort_tries_the_smoothed_copy_of_a_noisy_suspect_only(
    level: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    blob = shapes.blob(5, seed=3)
    reference = registration.build_reference(blob)
    suspect = attacks.scale_axes(attacks.crop(blob, 0.4), (1.5, 1.5, 1.0))
    if level:
        suspect = attacks.add_noise(suspect, level, seed=2)
    features = registered.describe(suspect)
    assert features is not None
    asked: list[object] = []
    # every registration before the last resort finds nothing, and so does the last resort
    monkeypatch.setattr(registration, "register", lambda *a, **k: [])
    monkeypatch.setattr(registered, "part_features", lambda m, f: [])
    monkeypatch.setattr(align, "register_in_place", lambda r, f, **k: asked.append(f) or [])
    assert registered.hypotheses("a", reference.to_bytes(), suspect, features) == []
    if level:
        assert registered.looks_noisy(suspect, features)
        assert asked == [features, registered.smoothed_features(suspect, features)]
    else:
        assert not registered.looks_noisy(suspect, features)
        assert asked == [features]
