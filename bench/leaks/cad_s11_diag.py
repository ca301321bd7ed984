"""Where a bench/leaks cell fails: each alignment the scan's registration finds, its error
against the attack's true pose, and the reading through the true pose (as
bench/paper/table9_oracle.py does for Table 9).

    python bench/leaks/cad_s11_diag.py --shapes l_bracket --seeds 0 --fixed-keys 1 \
        --only "crop 30% + scene + sim + noise"

Same arguments as run.py (the suspects, keys and marks are run.py's); the true pose is the last
similarity run.py applied (every other step of a case leaves the asset in place). Error: RMS
over the reference's points of the found map's image against the true map's, in reference radii.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run  # noqa: E402

from meshmark.core import robust  # noqa: E402
from meshmark.core.hashing import owner_codeword  # noqa: E402
from meshmark.core.keys import AssetKey  # noqa: E402
from meshmark.pipeline.scan import _read_analysis_mesh  # noqa: E402

STATE: dict = {"sims": [], "assets": []}
_similarity, _embed, _scan = run.similarity, run.embed_file, run.scan_file
_axis_scaled = run.axis_scaled


def axis_scaled(mesh, rng):
    V = mesh.vertices
    out = _axis_scaled(mesh, rng)
    c = V.mean(0)
    f = (out.vertices - c)[:, :] / np.where(np.abs(V - c) > 1e-12, V - c, np.nan)
    f = np.nanmedian(f, axis=0)
    M = np.eye(4)
    M[:3, :3] = np.diag(f)
    M[:3, 3] = c - f * c
    STATE["sims"].append(("axes", M))
    return out


def similarity(mesh, rng):
    V = mesh.vertices
    out = _similarity(mesh, rng)
    # recover x' = s R (x - c) + c + t from the vertices (exact up to rounding)
    P, Q = V - V.mean(0), out.vertices - out.vertices.mean(0)
    U, S, Wt = np.linalg.svd(Q.T @ P)
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Wt))])
    R = U @ D @ Wt
    s = float(np.trace(np.diag(S) @ D) / (P**2).sum())
    M = np.eye(4)
    M[:3, :3] = s * R
    M[:3, 3] = out.vertices.mean(0) - s * R @ V.mean(0)
    STATE["sims"].append(("sim", M))
    return out


def embed_file(*a, **k):
    out = _embed(*a, **k)
    STATE["assets"].append(out[0].asset_id)
    return out


def err(reference, A, T):
    X = np.asarray(reference.points, np.float64)[::5]
    q = (X - T[:3, 3]) @ np.linalg.inv(T[:3, :3]).T  # suspect-frame points of X
    Y = q @ A[:3, :3].T + A[:3, 3]
    return float(np.sqrt(((Y - X) ** 2).sum(1).mean()) / reference.radius)


def scan_file(path, *, settings, repo):
    from meshmark.core import registration
    from meshmark.core.mesh import Mesh
    from meshmark.core.registration import align
    from meshmark.pipeline import registered, shortlist

    M = STATE["sims"][-1][1]
    if len(STATE["sims"]) > 1 and STATE["sims"][-2][0] == "axes":  # axis scaling, then the sim
        M = M @ STATE["sims"][-2][1]
    T = np.linalg.inv(M)
    asset = STATE["assets"][-2]  # this seed's asset (the neighbour is embedded last)
    mesh = _read_analysis_mesh(Path(path), settings)
    features = registered.describe(mesh)
    sl = shortlist.shortlist(repo, features.descriptors, registered.REGISTRATION_K)
    print("   shortlist:", [(a == asset, round(float(s), 3)) for a, s in sl])
    key = AssetKey.from_bytes(repo.open_key(repo.sealed_keys([asset])[asset]))
    reference = registration.Reference.from_bytes(
        repo.open_reference(repo.sealed_references([asset])[asset]))
    owners = repo.owners_of_assets([asset])[asset]
    cw = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}

    def read(A, label):
        a = registration.Alignment(A, 1.0, 0.0, 1.0)
        part = registration.registered_part(mesh, reference, a, keep_vertices=True)
        if part is None:
            print(f"   {label}: no part")
            return
        sc = robust.detect(robust.analyze(part), key, cw, 200, in_original_frame=True)
        best = min(sc.items(), key=lambda kv: kv[1].log10_false_alarm)
        print(f"   {label}: best {best[0]} log10p {best[1].log10_false_alarm:.2f} "
              f"(part faces {len(part.faces)} of {len(mesh.faces)})")

    read(T, "TRUE pose")
    S = registered.symmetries(reference)
    def show(name, alignments):
        for a in alignments:
            e = min(err(reference, s @ a.matrix, T) for s in [np.eye(4), *S])
            print(f"   {name}: err {e:.4f} ov {a.overlap:.2f} cov {a.coverage:.2f} "
                  f"rmse {a.rmse:.4f} {a.model}")
    print("   views:", [len(v.keypoints) for v in features.views],
          "sample", len(features.sample.points))
    found = registration.register(reference, features, max_alignments=registered.REGISTERED)
    show("whole", found)
    if registered.wants_smoothed(mesh, features, found):
        calm = registered.smoothed_features(mesh, features)
        show("smoothed", registration.register(reference, calm, max_alignments=3) if calm else [])
    for i, piece in enumerate(registered.part_features(mesh, features)):
        show(f"part{i} ({len(piece.sample.points)} pts)",
             registration.register(reference, piece, max_alignments=3))
    found_on = dict.fromkeys(found, features)
    show("turned", registered.turned(reference, found, found_on))
    show("polished", registered.polished(reference, mesh, found, found_on, features))
    starts = align.whitened_starts(reference, features)
    print("   whitened starts' errors:",
          sorted(round(min(err(reference, s @ m, T) for s in [np.eye(4), *S]), 3)
                 for m, _ in starts))
    show("refined from the TRUE pose", align.refined(reference, features, [(T, True)]))
    show("whitened rotations",
         align.refined(reference, features, align.whitened_starts(reference, features)))
    if not found:
        show("in_place", align.register_in_place(reference, features, max_alignments=3))
    # the asset's component alone (the truth says which faces lie on the original)
    part = registration.registered_part(mesh, reference, registration.Alignment(T, 1, 0, 1))
    if part is not None:
        Ti = np.linalg.inv(T)
        back = Mesh.from_arrays(part.vertices @ Ti[:3, :3].T + Ti[:3, 3], part.faces)
        f2 = registration.describe_suspect(back)
        show("TRUE component alone", registration.register(reference, f2, max_alignments=3))
    return _scan(path, settings=settings, repo=repo)


run.similarity, run.embed_file, run.scan_file = similarity, embed_file, scan_file
run.axis_scaled = axis_scaled
if __name__ == "__main__":
    sys.argv[0] = "run.py"
    run.main(sys.argv[1:] + ["--out", "/tmp/cad11/diag.md"])
