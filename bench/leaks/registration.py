"""Registration of leaked copies to their original's reference: keypoint repeatability, success
rate and time per stage over the leaks of issue 9, on generated shapes (and the shared models
when MESHMARK_MODELS is set or --models is given).

    python bench/leaks/registration.py --seeds 2 --out bench/leaks/REGISTRATION.md
    python bench/leaks/registration.py --quick            # one shape, one seed, prints only

Leaks (meshmark.testing.leak_attacks): (a) crop 20-50 % by a random plane then a random
similarity (scale 0.2-5, translation 10 radii); (b) the similarity first; (c) merged with a
ground slab, two boxes and another model, in place and re-posed; (d) cropped 30 %, merged and
re-posed; (e) axis scaling 0.5-2 then re-posed; (f) each of (a)-(e) plus noise 0.3 % or
simplification 50 %. A registration succeeds when one returned alignment maps the kept
vertices of the original within TOLERANCE of where they belong. Negatives: every reference
against the other originals' leaks (alignments returned there are false). With --read, every
original is marked (64 bits, 60 dB) and the key is read on each alignment's registered part:
owner named = false-alarm probability <= 1e-6 and every wrong owner above 1e-2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from bench.common import command_line, git_revision, load_mesh, machine, now  # noqa: E402
from meshmark.core.registration import (  # noqa: E402
    build_reference,
    describe_suspect,
    register,
    registered_part,
)
from meshmark.core.registration.features import VOXEL  # noqa: E402
from meshmark.core.registration.keypoints import CURVATURE, EDGE  # noqa: E402
from meshmark.testing import shapes  # noqa: E402
from meshmark.testing.leak_attacks import (  # noqa: E402
    make_leak,
    registration_error,
    simplified,
    with_noise,
)

TOLERANCE = 2e-3  # of the original's RMS radius
SHAPES = {
    "blob3": lambda: shapes.blob(5, seed=3),
    "blob7": lambda: shapes.blob(5, seed=7),
    "rounded_box": lambda: shapes.rounded_box(5),
    "prism": lambda: shapes.extruded_polygon(6, 24, 16),
}
MODELS = ("bunny", "horse", "dragon", "cow")


def leaks(original, seed: int, other):
    """Every leak of one seed: (group, Leak)."""
    out = []
    for fraction in (0.2, 0.3, 0.4, 0.5):
        out.append(("a", make_leak(original, "a", 10 * seed + int(10 * fraction), fraction)))
        out.append(("b", make_leak(original, "b", 10 * seed + int(10 * fraction), fraction)))
    out.append(("c", make_leak(original, "c-place", seed, other=other)))
    out.append(("c", make_leak(original, "c", seed, other=other)))
    out.append(("d", make_leak(original, "d", seed, 0.3, other=other)))
    out.append(("e", make_leak(original, "e", seed)))
    for kind in ("a", "b", "c", "d", "e"):
        base = make_leak(original, kind, 100 + seed, 0.3, other=other)
        out.append(("f", with_noise(base, 0.003, seed, original)))
        out.append(("f", simplified(base, 0.5)))
    return out


def repeatability(reference, features, leak) -> dict[int, float]:
    """Per detector kind: of the suspect keypoints on the asset, the fraction with a reference
    keypoint within 2 voxels, in the pairing of suspect view and reference size level where it is
    highest (the one the registration uses); the whitened views for axis-scaled leaks."""
    h = VOXEL * reference.radius
    inv = np.linalg.inv(leak.truth)
    surface = cKDTree(np.asarray(reference.points, np.float64))
    best: dict[int, float] = {}
    if "axes" in leak.name and features.affine is not None:
        view = features.affine
        Winv = np.linalg.inv(features.whitening)
        back = (view.keypoints @ Winv.T + features.centre) @ inv[:3, :3].T + inv[:3, 3]
        ref_white = reference.affine_keypoints @ np.linalg.inv(reference.whitening).T
        pairs = [(view, back, ref_white + reference.centre, None)]
    else:
        pairs = []
        for view in features.views:
            back = view.keypoints @ inv[:3, :3].T + inv[:3, 3]
            for level in np.unique(reference.keypoint_level):
                rows = reference.keypoint_level == level
                pairs.append((view, back, reference.keypoints[rows], level))
    for view, back, target, _ in pairs:
        on_asset = surface.query(back)[0] < 1.0 * h
        if not np.any(on_asset) or len(target) == 0:
            continue
        d = cKDTree(np.asarray(target, np.float64)).query(back)[0]
        for kind in (EDGE, CURVATURE):
            sel = on_asset & (view.kinds == kind)
            if np.count_nonzero(sel) >= 5:
                best[kind] = max(best.get(kind, 0.0), float(np.mean(d[sel] < 2.0 * h)))
    return best


def read_owner(marked_key, owners, leak, reference, found):
    """(named, least log10 false alarm of the owner) over the alignments' registered parts."""
    from meshmark.core import api

    best, named = 0.0, False
    tries = len(owners) * max(1, len(found))
    for a in found:
        part = registered_part(leak.mesh, reference, a)
        if part is None:
            continue
        try:
            scores = api.detect(api.analyze(part), marked_key, owners, n_candidates=tries)
        except Exception:  # noqa: BLE001 - a degenerate part reads as nothing
            continue
        mine = scores["owner0"].false_alarm_probability
        others = min(s.false_alarm_probability for o, s in scores.items() if o != "owner0")
        best = min(best, scores["owner0"].log10_false_alarm)
        named |= mine <= 1e-6 and others > 1e-2
    return named, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--shapes", default=",".join(SHAPES))
    parser.add_argument("--models", default="auto", help="comma list, 'none', or auto")
    parser.add_argument("--model-seeds", type=int, default=1)
    parser.add_argument("--read", action="store_true", help="mark, then read the key")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    originals = {name: SHAPES[name] for name in args.shapes.split(",") if name}
    models: tuple[str, ...] = ()
    if args.models == "auto":
        models = MODELS if "MESHMARK_MODELS" in os.environ else ()
    elif args.models != "none":
        models = tuple(args.models.split(","))
    if args.quick:
        originals, models, args.seeds = {"blob3": SHAPES["blob3"]}, (), 1
    started = machine()
    t_start = time.time()
    rows = []  # (original, group, leak name, ok, error, n alignments, t describe, t register, rep)
    ref_rows = []
    negatives = []
    read_rows = []
    meshes = {name: make() for name, make in originals.items()}
    for name in models:
        meshes[name] = load_mesh(name)
    other = shapes.rounded_box(4)
    references = {}
    for name, mesh in meshes.items():
        t = time.perf_counter()
        reference = build_reference(mesh)
        t_ref = time.perf_counter() - t
        references[name] = reference
        kinds = [int(np.count_nonzero(reference.keypoint_level == lev)) for lev in range(3)]
        ref_rows.append(
            (
                name,
                mesh.n_vertices,
                t_ref,
                len(reference.to_bytes()),
                kinds,
                len(reference.affine_keypoints),
            )
        )
        print(
            f"{name}: {mesh.n_vertices} vertices, reference {t_ref:.2f} s, "
            f"{len(reference.to_bytes()) / 1024:.0f} KB",
            flush=True,
        )
    for name, mesh in meshes.items():
        reference = references[name]
        seeds = args.model_seeds if name in models else args.seeds
        marked_key = owners = None
        marked = mesh
        if args.read:
            from meshmark.core import api
            from meshmark.core.hashing import owner_codeword

            analysis = api.analyze(mesh)
            marked_key = api.create_key(analysis, n_bits=64, secret=bytes(32))
            owners = {
                f"owner{i}": owner_codeword(marked_key.secret, f"owner{i}", 64) for i in range(3)
            }
            marked = mesh.with_vertices(api.embed(analysis, marked_key, owners["owner0"]).vertices)
        for seed in range(seeds):
            for group, leak in leaks(marked, seed, other):
                t = time.perf_counter()
                features = describe_suspect(leak.mesh)
                t_desc = time.perf_counter() - t
                t = time.perf_counter()
                found = register(reference, features)
                t_reg = time.perf_counter() - t
                error = min(
                    (registration_error(a.matrix, leak, mesh) for a in found), default=np.inf
                )
                rep = repeatability(reference, features, leak)
                rows.append(
                    (
                        name,
                        group,
                        leak.name,
                        error < TOLERANCE,
                        error,
                        len(found),
                        t_desc,
                        t_reg,
                        rep,
                        leak.mesh.n_vertices,
                    )
                )
                line = (
                    f"  {name} s{seed} {leak.name:28s} {'ok ' if error < TOLERANCE else 'FAIL'}"
                    f" err {error:.1e} n {len(found)} describe {t_desc:.2f} s register "
                    f"{t_reg:.2f} s rep {', '.join(f'{k}:{v:.2f}' for k, v in rep.items())}"
                )
                if args.read and marked_key is not None:
                    named, least = read_owner(marked_key, owners, leak, reference, found)
                    read_rows.append((name, group, named))
                    line += f" named {named} ({least:.1f})"
                print(line, flush=True)
    # negatives: every reference against the other originals' leaks
    for sname, smesh in meshes.items():
        for _group, leak in leaks(smesh, 0, other)[::5]:
            features = describe_suspect(leak.mesh)
            for rname, reference in references.items():
                if rname == sname:
                    continue
                t = time.perf_counter()
                found = register(reference, features)
                negatives.append(
                    (
                        rname,
                        sname,
                        leak.name,
                        len(found),
                        max((a.coverage for a in found), default=0.0),
                        time.perf_counter() - t,
                    )
                )
        print(f"negatives on {sname} done", flush=True)
    report = render(args, started, t_start, rows, ref_rows, negatives, read_rows)
    print(report)
    if args.out:
        args.out.write_text(report)


def render(args, started, t_start, rows, ref_rows, negatives, read_rows) -> str:
    load_end = os.getloadavg()
    out = [
        "# Registration of leaked copies (core/registration)",
        "",
        f"`{command_line()}`",
        "",
        f"{now()}, revision {git_revision()}; {started}; at the end "
        f"{load_end[0]:.1f} / {load_end[1]:.1f} / {load_end[2]:.1f}; "
        f"{time.time() - t_start:.0f} s in all. Times are wall-clock on this shared machine "
        "(single-threaded code): compare them only within this run.",
        "",
        f"Success: an alignment maps the original's kept vertices within {TOLERANCE:g} of its "
        "RMS radius (a lattice cell of the default key is ~0.2 radii, its QIM step ~0.006).",
        "",
        "## References",
        "",
        "| original | vertices | build_reference s | bytes | keypoints per size level | "
        "whitened keypoints |",
        "|---|---|---|---|---|---|",
    ]
    for name, n, t, size, kinds, k2 in ref_rows:
        out.append(f"| {name} | {n} | {t:.2f} | {size} | {' / '.join(map(str, kinds))} | {k2} |")
    out += [
        "",
        "## Success rate per leak group",
        "",
        "| original | (a) | (b) | (c) | (d) | (e) | (f) |",
        "|---|---|---|---|---|---|---|",
    ]
    by = defaultdict(list)
    for r in rows:
        by[(r[0], r[1])].append(r[3])
    for name in dict.fromkeys(r[0] for r in rows):
        cells = []
        for g in "abcdef":
            v = by.get((name, g), [])
            cells.append(f"{sum(v)}/{len(v)}" if v else "-")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    total = [r[3] for r in rows if r[1] != "f"]
    total_f = [r[3] for r in rows if r[1] == "f"]
    out += ["", f"(a)-(e): {sum(total)}/{len(total)}; (f): {sum(total_f)}/{len(total_f)}.", ""]
    if read_rows:
        out += [
            "## Owner named on the registered part (64 bits, 60 dB, 3 owners)",
            "",
            "| original | (a) | (b) | (c) | (d) | (e) | (f) |",
            "|---|---|---|---|---|---|---|",
        ]
        rb = defaultdict(list)
        for name, g, named in read_rows:
            rb[(name, g)].append(named)
        for name in dict.fromkeys(r[0] for r in read_rows):
            cells = [
                f"{sum(rb[(name, g)])}/{len(rb[(name, g)])}" if rb.get((name, g)) else "-"
                for g in "abcdef"
            ]
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("")
    out += [
        "## Keypoint repeatability (median over leaks; edge points / curvature points)",
        "",
        "| group | edge | curvature | leaks with curvature points |",
        "|---|---|---|---|",
    ]
    for g in "abcdef":
        sel = [r[8] for r in rows if r[1] == g]
        if not sel:
            continue
        e = [x[EDGE] for x in sel if EDGE in x]
        c = [x[CURVATURE] for x in sel if CURVATURE in x]
        out.append(
            f"| ({g}) | {np.median(e) if e else float('nan'):.2f} | "
            f"{np.median(c) if c else float('nan'):.2f} | {len(c)}/{len(sel)} |"
        )
    out += [
        "",
        "## Time per stage (s; median / max over leaks)",
        "",
        "| group | suspect vertices (median) | describe_suspect | register |",
        "|---|---|---|---|",
    ]
    for g in "abcdef":
        sel = [r for r in rows if r[1] == g]
        if not sel:
            continue
        d = [r[6] for r in sel]
        t = [r[7] for r in sel]
        nv = int(np.median([r[9] for r in sel]))
        out.append(
            f"| ({g}) | {nv} | {np.median(d):.2f} / {max(d):.2f} | "
            f"{np.median(t):.2f} / {max(t):.2f} |"
        )
    out += ["", "## Negatives (a reference against another original's leaks)", ""]
    false = [n for n in negatives if n[3] > 0]
    times = [n[5] for n in negatives]
    out.append(
        f"{len(negatives)} pairs; {len(false)} gave an alignment "
        f"({sum(n[3] for n in negatives)} alignments in all); register median "
        f"{np.median(times) if times else 0:.2f} s, max {max(times) if times else 0:.2f} s."
    )
    for n in false:
        out.append(f"- reference {n[0]} on {n[1]} {n[2]}: {n[3]} alignment(s), coverage {n[4]:.2f}")
    failures = [r for r in rows if not r[3]]
    out += ["", "## Failures", ""]
    out += [f"- {r[0]} {r[2]}: best error {r[4]:.2g}, {r[5]} alignment(s)" for r in failures]
    if not failures:
        out.append("none")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
