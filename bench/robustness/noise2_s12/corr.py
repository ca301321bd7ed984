# ruff: noqa  (a diagnostic script, kept as it was run: bench/robustness/NOISE2_S12.md)
"""The correlation of the cells' noise between neighbouring cells (24 draws of 2 % noise, the
mean shift removed), and how often neighbours carry the same bit.

    python bench/robustness/noise2_s12/corr.py blob bunny dragon   # from the repository root
"""

import hashlib
import sys

sys.path.insert(0, "bench")
sys.path.insert(0, "bench/robustness")
import numpy as np
from noise2_s12_headroom import load
from scipy.spatial import cKDTree

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.robust.analysis import c_order, sample_area
from meshmark.core.robust.cells import reader_of, statistics
from meshmark.core.robust.key import read_key, stored_pose
from meshmark.testing import attacks

for model in sys.argv[1:]:
    mesh = load(model)
    an = api.analyze(mesh)
    faces = c_order(mesh.faces)
    key = read_key(
        api.create_key(
            an,
            64,
            secret=hashlib.sha256(f"noise2_s12 {model} 64 0".encode()).digest(),
            target_snr_db=60,
        )
    )
    code = owner_codeword(key.secret, "owner-0", 64)
    marked = mesh.with_vertices(api.embed(an, key, code, target_snr_db=60).vertices)
    reader = reader_of(key)
    pose = stored_pose(key)

    def st(m):
        u = np.ascontiguousarray(pose.coordinates(m.vertices))
        return statistics(u, faces, sample_area(u, faces), reader.cells)

    W1, S1 = st(marked)
    E = np.array([st(attacks.add_noise(marked, 0.02, seed=5000 + d))[1] - S1 for d in range(24)])
    R = E - E.mean(0)
    ref = float(key.params["reference_cell_area"])
    use = ref * float(key.params["min_cell_weight"]) <= W1
    idx = np.flatnonzero(use)
    C = reader.cells.centres[idx]
    sd = R[:, idx].std(0)
    Rn = R[:, idx] / sd
    tree = cKDTree(C)
    dist, nb = tree.query(C, k=7)
    rho = [np.mean(Rn[:, i] * Rn[:, nb[i, j]]) for j in range(1, 7) for i in range(len(idx))]
    rho = np.array(rho).reshape(6, -1)
    bits = reader.table_bits[idx]
    same = bits[:, None] == bits[nb[:, 1:]]
    print(
        model,
        "cells",
        len(idx),
        "neighbour corr by rank",
        np.round(rho.mean(1), 3),
        "same-bit neighbours",
        same.mean().round(3),
        "bias^2/var",
        np.round(np.median(E.mean(0)[idx] ** 2 / R[:, idx].var(0)), 2),
    )
