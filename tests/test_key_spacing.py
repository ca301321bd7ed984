"""A new key's lattice spacing: the bisection decides three of its steps per pass over the faces
(every spacing they may try, measured at once), and ends on the spacing, and the reference cell
area, that one spacing per pass gave."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.core import api, kernels
from meshmark.core.lattice import Lattice, cube_areas, sample_points
from meshmark.core.robust.analysis import c_order, own
from meshmark.core.robust.key import DEFAULTS, key_params
from meshmark.testing.shapes import blob, box, rounded_box


def _plain_spacing(analysis, n_bits: int) -> tuple[float, float]:
    """The bisection as it was written before, one spacing at a time in numpy."""
    u, area = analysis.own_coordinates, analysis.own_sample_area
    points = sample_points(u, c_order(analysis.mesh.faces))
    weights = np.repeat(area, 3)
    wanted = n_bits * DEFAULTS["cells_per_bit"]

    def well_filled(spacing):
        _, W = cube_areas(points, weights, Lattice(np.eye(3), np.zeros(3), spacing))
        reference = float(np.median(W))
        return int(np.count_nonzero(DEFAULTS["min_cell_weight"] * reference <= W)), reference

    guess = float(np.sqrt(2.3 * float(weights.sum()) / wanted))
    lo, hi = guess / 2.0, guess * 2.0
    for _ in range(9):
        mid = float(np.sqrt(lo * hi))
        lo, hi = (mid, hi) if well_filled(mid)[0] > wanted else (lo, mid)
    return lo, well_filled(lo)[1]


@pytest.mark.parametrize(
    "mesh, n_bits",
    [(blob(4, seed=3), 32), (rounded_box(4), 32), (rounded_box(5), 64), (box(12), 16)],
    ids=["blob", "rounded_box-32", "rounded_box-64", "box"],
)
def test_the_spacing_is_the_one_spacing_at_a_time_bisection(mesh, n_bits):
    analysis = own(api.analyze(mesh))
    p = key_params(analysis, n_bits)
    assert (p["spacing"], p["reference_cell_area"]) == _plain_spacing(analysis, n_bits)


def test_cube_areas_at_many_spacings_are_each_spacings_cube_areas():
    analysis = own(api.analyze(rounded_box(4)))
    u, area, faces = analysis.own_coordinates, analysis.own_sample_area, analysis.mesh.faces
    spacings = [0.05, 0.1, 0.137, 0.3]
    got = kernels.cube_areas_at(u, c_order(faces), area, spacings)
    assert got is not None
    for spacing, W in zip(spacings, got, strict=True):
        _, expected = cube_areas(sample_points(u, faces), np.repeat(area, 3),
                                 Lattice(np.eye(3), np.zeros(3), spacing))  # fmt: skip
        assert np.array_equal(np.sort(W), np.sort(expected))
    assert kernels.cube_areas_at(u, c_order(faces), area, spacings, limit=10) is None


@pytest.mark.parametrize("mesh", [blob(4, seed=5), rounded_box(4)], ids=["blob", "rounded_box"])
def test_the_plan_taken_from_the_cell_tables_survey_is_the_plan_measured_again(mesh):
    from meshmark.core.robust import embedding
    from meshmark.core.robust.key import table_and_survey, with_params

    analysis = own(api.analyze(mesh))
    key = api.create_key(analysis, 32, secret=b"p" * 32, target_snr_db=55.0)
    table, survey = table_and_survey(analysis, key)
    surveyed = embedding._surveyed_plan(analysis, with_params(key, table), survey)
    measured = embedding._new_plan(analysis, key)
    assert len(surveyed.samples.sample) < len(survey.samples.sample)  # the survey held more
    for name in ("area", "u0", "S0", "table_bits", "dither"):
        assert np.array_equal(getattr(surveyed, name), getattr(measured, name)), name
    for a, b in zip(surveyed.layout, measured.layout, strict=True):
        assert np.array_equal(a, b) and a.dtype == b.dtype
    for name in ("sample", "cell", "weight"):
        a, b = getattr(surveyed.samples, name), getattr(measured.samples, name)
        assert np.array_equal(a, b) and a.dtype == b.dtype, name
