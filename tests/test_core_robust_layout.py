"""The displacement layouts (core/robust/layout.py): keys of schema 4 (the default normal layout,
the opt-in matched one) that mark and read, and keys of the window layout exactly as before."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api, robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.metrics import snr_db
from meshmark.core.robust import informed, layout
from meshmark.core.robust.cells import measured_gain
from meshmark.core.robust.embedding import embedding_plan
from meshmark.core.robust.informed import MODULATION_SCHEMA
from meshmark.testing.shapes import blob, rounded_box

MATCHED = {"displacement": "matched", "modulation": "qim"}  # schema 4 (antipodal: schema 5)


@pytest.mark.parametrize("mesh", [blob(4, seed=3), rounded_box(4)], ids=["blob", "rounded_box"])
def test_a_matched_key_marks_at_the_target_and_reads_every_bit(mesh):
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, secret=b"m" * 32, params=MATCHED, target_snr_db=55.0)
    assert key.params["schema"] == layout.DISPLACEMENT_SCHEMA
    assert key.params["displacement"] == "matched"
    code = owner_codeword(key.secret, "owner", 32)
    result = api.embed(analysis, key, code, target_snr_db=55.0)
    assert result.snr_db >= 55.0
    marked = api.analyze(mesh.with_vertices(result.vertices))
    soft = api.extract(marked, key)
    assert np.array_equal(soft.z > 0, code)
    scores = api.detect(marked, key, {"owner": code, "other": ~code}, 2)
    assert scores["owner"].false_alarm_probability <= 1e-6
    assert scores["other"].false_alarm_probability > 1e-2


def test_the_window_layout_is_the_key_issued_before_the_field(monkeypatch):
    """Asking for the window layout of a QIM key gives the very key the default gave while it
    was the window layout and QIM (as every key before the fields): schema 3, no field, and the
    same copy to the last bit (bench/speed/keys_identical.py compares such keys with an earlier
    revision's)."""
    mesh = blob(4, seed=7)
    analysis = api.analyze(mesh)
    asked = api.create_key(analysis, 32, secret=b"w" * 32, target_snr_db=55.0,
                           params={"displacement": "window", "modulation": "qim"})  # fmt: skip
    default = api.create_key(api.analyze(mesh), 32, secret=b"w" * 32, target_snr_db=55.0,
                             params={"modulation": "qim"})  # fmt: skip
    assert default.params["schema"] == layout.DISPLACEMENT_SCHEMA  # the default is another
    monkeypatch.setattr(layout, "DEFAULT", layout.WINDOW)
    monkeypatch.setattr(informed, "DEFAULT", informed.QIM)
    plain = api.create_key(api.analyze(mesh), 32, secret=b"w" * 32, target_snr_db=55.0)
    assert asked.params == plain.params
    assert plain.params["schema"] == robust.SCHEMA and "displacement" not in plain.params
    code = owner_codeword(plain.secret, "owner", 32)
    a = api.embed(analysis, plain, code, 55.0).vertices
    b = api.embed(api.analyze(mesh), asked, code, 55.0).vertices
    assert np.array_equal(a, b)


def test_an_unknown_layout_is_refused_for_marking_and_read_all_the_same():
    """A key of a layout this meshmark does not write (a later one) cannot mark, but reads: the
    reading does not depend on how the mark was written."""
    with pytest.raises(MeshmarkError, match="displacement"):
        api.create_key(api.analyze(blob(3, seed=1)), 16, secret=b"u" * 32,
                       params={"displacement": "spiky"})  # fmt: skip
    mesh = blob(3, seed=1)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 16, secret=b"u" * 32, target_snr_db=50.0)
    code = owner_codeword(key.secret, "owner", 16)
    marked = api.analyze(mesh.with_vertices(api.embed(analysis, key, code, 50.0).vertices))
    later = AssetKey(key.secret, key.profile, key.n_bits, {**key.params, "displacement": "later"})
    with pytest.raises(MeshmarkError, match="displacement"):
        api.embed(api.analyze(mesh), later, code, 50.0)
    assert np.array_equal(api.extract(marked, later).z, api.extract(marked, key).z)


def test_a_schema_4_key_is_read_and_a_newer_one_refused():
    key = api.create_key(api.analyze(blob(3, seed=2)), 16, secret=b"r" * 32, params=MATCHED,
                         target_snr_db=50.0)  # fmt: skip
    assert robust.read_key(key) is key
    newer = AssetKey(key.secret, key.profile, key.n_bits,
                     {**key.params, "schema": MODULATION_SCHEMA + 1})  # fmt: skip
    with pytest.raises(MeshmarkError, match="schema"):
        robust.read_key(newer)


def test_a_unit_shift_moves_a_matched_cell_by_one_and_costs_less():
    """The matched move is scaled so that a unit shift moves its cell's statistic by one to first
    order (the window layout's moves it by its window's mean weight, about a half); at the same
    statistic move its world energy is below the window layout's (Cauchy-Schwarz, up to the
    vertices a cell shares with its neighbours and the amplitude's clip): 4 % less on this
    regular mesh, 35-45 % on horse and dragon (bench/robustness/ENERGY_LAYOUT.md)."""
    mesh = rounded_box(4)
    analysis = robust.analyze(mesh)
    keys = {name: api.create_key(analysis, 32, secret=b"g" * 32, target_snr_db=55.0,
                                 params={"displacement": name}) for name in layout.LAYOUTS}
    energy = {}
    for name, key in keys.items():
        plan = embedding_plan(analysis, key)
        cell, amp, direction = plan.move
        delta = 1e-6
        gain = measured_gain(plan.u0, plan.faces, plan.cells, (cell, amp), plan.samples, delta,
                             plan.S0, directions=direction)  # fmt: skip
        if name == "matched":
            assert np.median(gain) == pytest.approx(1.0, abs=0.02)
        inverse = np.linalg.inv(robust.stored_pose(key).frame)
        world = np.sum((direction @ inverse.T) ** 2, axis=1)
        per_cell = np.bincount(cell[cell >= 0], amp[cell >= 0] ** 2, len(gain)) * world
        energy[name] = per_cell / gain**2  # world energy per unit of statistic move squared
    ratio = energy["matched"] / energy["window"]
    assert float(np.sum(energy["matched"]) / np.sum(energy["window"])) < 0.97
    assert float(np.max(ratio)) < 1.1  # the vertices shared with a neighbour: not much above


def test_matched_copies_meet_the_target_snr():
    mesh = blob(4, seed=9)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 32, secret=b"t" * 32, params=MATCHED, target_snr_db=55.0)
    for owner in ("a", "b", "c"):
        V = api.embed(analysis, key, owner_codeword(key.secret, owner, 32), 55.0).vertices
        assert snr_db(mesh.vertices, V) >= 55.0


@pytest.mark.slow
def test_a_matched_key_stays_calibrated_on_innocent_draws():
    """The reading is the window layout's (no codeword enters it): wrong owners on a matched copy
    and any codeword on the unmarked original give valid p-values (at most the 1 - 1e-4 quantile
    of Binomial(N, level) draws at or below each level; none at the match threshold), as
    tests/test_calibration.py checks for the default keys."""
    from scipy.stats import binom

    rng = np.random.default_rng(20261224)
    mesh = blob(subdivisions=4)
    analysis = api.analyze(mesh)
    key = api.create_key(analysis, 64, secret=b"c" * 32, params=MATCHED)
    marked = api.analyze(mesh.with_vertices(
        api.embed(analysis, key, owner_codeword(key.secret, "alice", 64)).vertices))
    alice = api.detect(marked, key, {"alice": owner_codeword(key.secret, "alice", 64)})["alice"]
    assert alice.false_alarm_probability <= 1e-6
    p = []
    for suspect, n in ((marked, 800), (analysis, 400)):
        codewords = {f"w{i}": rng.random(64) < 0.5 for i in range(n)}
        scores = api.detect(suspect, key, codewords, n_candidates=1)
        p += [s.false_alarm_probability for s in scores.values()]
    p = np.array(p)
    assert np.min(p) > 1e-6
    for level in (1e-1, 1e-2, 1e-3):
        assert np.sum(p <= level) <= binom.ppf(1 - 1e-4, len(p), level)
