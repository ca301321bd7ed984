"""Leaks benchmark: copies cut, moved, rescaled or put in a scene, scanned through ``scan_file``.

    python bench/leaks/run.py [--shapes blob,rounded_box,box] [--seeds 0] [--owners 3]
                              [--crops 20,30,40,50] [--models] [--bits 64]
                              [--out bench/leaks/RESULTS.md] [--fixed-keys SEED]
                              [--modulation {qim,antipodal}]

Per model (generated shapes of ``meshmark.testing.shapes``; with ``--models`` also the shared
models of ``MESHMARK_MODELS``) and seed: a fresh SQLite registry under a temporary home, default
settings (robust profile, 64 bits or ``--bits``, 60 dB, the product's modulation or
``--modulation``, written in the home's ``meshmark.toml`` as a user would), the model marked
with the real ``embed_file`` for ``--owners`` owners, and a neighbour asset (another shape)
registered too.
Each case below is one owner's copy (owners dealt round robin), written as PLY and scanned with
the real ``scan_file``:

* (a) cropped by a random plane (20/30/40/50 % of the vertices removed), then a random similarity
  (rotation, scale 0.2-5 log-uniform, translation of 10 radii in a random direction);
* (b) the similarity first, then the crop;
* (c) merged into one mesh with a ground slab (``--slab`` radii square, default 4), two boxes and
  the neighbour asset's unmarked original, in place, then the whole scene re-posed by a random
  similarity;
* (d) cropped 30 %, merged as in (c), re-posed;
* (e) scaled along its axes by factors in 0.5-2, then re-posed;
* (f) each of (a)-(e) (crop 30 % for a and b) plus uniform noise 0.3 % of the mean radius, and
  plus simplification 50 % (MeshLab quadric collapse).

Negatives (must give no match): the unmarked original cropped and re-posed, and in a scene; a
foreign model (a shape never registered) re-posed, cropped; the foreign model in a scene beside
the neighbour's unmarked original, re-posed. Named = verdict match with the right asset and
owner, p <= 1e-6, and every other candidate's p above 1e-2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from meshmark.core.mesh import Mesh
from meshmark.pipeline.config import (
    CONFIG_FILE_NAME,
    DEFAULT_MODULATION,
    MODULATIONS,
    Settings,
    load_settings,
)
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.scan import MATCH, scan_file
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing import attacks, shapes
from meshmark.testing.leak_attacks import rotation

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # bench/common.py

from common import MODEL_NAMES, command_line, git_revision, load_mesh, machine, now  # noqa: E402

NAMED_P = 1e-6
WRONG_P = 1e-2
NOISE = 0.003
SIMPLIFY = 0.5

SHAPES = {
    "blob": lambda: shapes.blob(5, seed=7),
    "rounded_box": lambda: shapes.rounded_box(5),
    "box": lambda: shapes.box(30),
    # CAD-like parts with flat faces and sharp creases (not in the committed table's default)
    "l_bracket": lambda: shapes.l_bracket(),
    "stepped_block": lambda: shapes.stepped_block(),
    "tube": lambda: shapes.tube(),
}
NEIGHBOUR = lambda: shapes.blob(4, seed=23)  # noqa: E731  the other registered asset
FOREIGN = lambda: shapes.blob(5, seed=41)  # noqa: E731  never registered


# ------------------------------------------------------------------------- geometry


def radius(V: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(V - V.mean(axis=0), axis=1)))


def similarity(mesh: Mesh, rng: np.random.Generator) -> Mesh:
    """Random rotation, scale 0.2-5 (log-uniform), translation of 10 radii."""
    V = mesh.vertices
    scale = float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    t = direction * 10.0 * radius(V) * scale
    c = V.mean(axis=0)
    return mesh.with_vertices(scale * (V - c) @ rotation(rng).T + c + t)


def plane_crop(mesh: Mesh, fraction: float, rng: np.random.Generator) -> Mesh:
    direction = rng.normal(size=3)
    return attacks.crop(mesh, fraction, direction / np.linalg.norm(direction))


def merge(*meshes: Mesh) -> Mesh:
    V, F, offset = [], [], 0
    for m in meshes:
        V.append(m.vertices)
        F.append(m.faces + offset)
        offset += len(m.vertices)
    return Mesh.from_arrays(np.vstack(V), np.vstack(F))


def placed(mesh: Mesh, centre: np.ndarray, size: float) -> Mesh:
    V = mesh.vertices
    return mesh.with_vertices((V - V.mean(axis=0)) / radius(V) * size + centre)


DEFAULT_SLAB = 4.0  # side of the ground slab, in radii of the asset (--slab)
SLAB = DEFAULT_SLAB


def scene(asset: Mesh, neighbour: Mesh, rng: np.random.Generator) -> Mesh:
    """``asset`` in place on a ground slab ``SLAB`` radii square, with two boxes and
    ``neighbour`` beside it."""
    V = asset.vertices
    r, c = radius(V), V.mean(axis=0)
    low = V.min(axis=0)
    slab = shapes.box(12, (SLAB, SLAB, 0.2))
    slab = slab.with_vertices((slab.vertices - slab.vertices.mean(axis=0)) * r
                              + np.array([c[0], c[1], low[2] - 0.15 * r]))  # fmt: skip
    boxes = [placed(shapes.box(6), c + r * np.array([2.2, s, 0.0]), 0.5 * r) for s in (-1.5, 1.5)]
    side = rng.choice([-1.0, 1.0])
    other = placed(neighbour, c + r * np.array([-2.4 * side, 0.0, 0.0]), 0.9 * r)
    return merge(asset, slab, *boxes, other)


def axis_scaled(mesh: Mesh, rng: np.random.Generator) -> Mesh:
    V = mesh.vertices
    c = V.mean(axis=0)
    return mesh.with_vertices((V - c) * rng.uniform(0.5, 2.0, 3) + c)


# ------------------------------------------------------------------------- cases


def positive_cases(crops: list[int]) -> list[tuple[str, object]]:
    """(name, f(mesh, neighbour, rng) -> Mesh) of every positive case."""
    base: list[tuple[str, object]] = []
    for pct in crops:
        f = pct / 100
        base.append((f"a crop {pct}% + sim",
                     lambda m, n, g, f=f: similarity(plane_crop(m, f, g), g)))
        base.append((f"b sim + crop {pct}%",
                     lambda m, n, g, f=f: plane_crop(similarity(m, g), f, g)))
    base.append(("c scene + sim", lambda m, n, g: similarity(scene(m, n, g), g)))
    base.append(("d crop 30% + scene + sim",
                 lambda m, n, g: similarity(scene(plane_crop(m, 0.3, g), n, g), g)))
    base.append(("e axis scale + sim", lambda m, n, g: similarity(axis_scaled(m, g), g)))
    extra = []
    for name, fn in base:
        if name.startswith(("a ", "b ")) and "30%" not in name:
            continue
        extra.append((f"f {name[2:]} + noise",
                      lambda m, n, g, fn=fn: attacks.add_noise(fn(m, n, g), NOISE, 0)))
        extra.append((f"f {name[2:]} + simplify",
                      lambda m, n, g, fn=fn: attacks.simplify(fn(m, n, g), SIMPLIFY)))
    return base + extra


def negative_cases() -> list[tuple[str, object]]:
    """(name, f(unmarked, neighbour, foreign, rng) -> Mesh)."""
    return [
        ("unmarked crop 30% + sim", lambda u, n, x, g: similarity(plane_crop(u, 0.3, g), g)),
        ("unmarked scene + sim", lambda u, n, x, g: similarity(scene(u, n, g), g)),
        ("foreign sim", lambda u, n, x, g: similarity(x, g)),
        ("foreign crop 30% + sim", lambda u, n, x, g: similarity(plane_crop(x, 0.3, g), g)),
        ("foreign beside neighbour + sim", lambda u, n, x, g: similarity(scene(x, n, g), g)),
    ]


# ------------------------------------------------------------------------- running


def outcome(result, asset_id: str | None, owner: str | None) -> dict:
    best = result.best
    out = {
        "verdict": result.verdict,
        "log10_p": None if best is None else round(best.score.log10_false_alarm, 2),
        "best": None if best is None else f"{best.asset_id}/{best.owner_id}",
        "registered": bool(best is not None and best.alignment is not None),
        "tests": result.tests,
    }
    if owner is None:
        out["ok"] = result.verdict != MATCH
        return out
    right = best is not None and best.asset_id == asset_id and best.owner_id == owner
    wrong = [c for c in result.candidates
             if (c.asset_id, c.owner_id) != (asset_id, owner)]  # fmt: skip
    out["ok"] = bool(
        right and result.verdict == MATCH and best.score.false_alarm_probability <= NAMED_P
        and all(c.score.false_alarm_probability > WRONG_P for c in wrong)
    )
    return out


def bench_settings(root: Path, n_bits: int | None = None,
                   modulation: str = DEFAULT_MODULATION) -> Settings:
    """Settings of a fresh home under ``root``: defaults, ``n_bits`` as a flag, and ``modulation``
    in the home's ``meshmark.toml``, the way a user opts in to antipodal keys."""
    home = root / "home"
    home.mkdir(parents=True, exist_ok=True)
    (home / CONFIG_FILE_NAME).write_text(f'modulation = "{modulation}"\n')
    return load_settings(home=home, environ={}, n_bits=n_bits)


def run_model(name: str, mesh: Mesh, seed: int, n_owners: int, crops: list[int],
              n_bits: int | None = None, only: str | None = None,
              modulation: str = DEFAULT_MODULATION) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="meshmark-leaks-") as tmp:
        root = Path(tmp)
        settings = bench_settings(root, n_bits, modulation)
        repo = open_repository(settings, create=True)
        owners = [f"owner-{i}" for i in range(n_owners)]
        for o in [*owners, "neighbour-owner"]:
            repo.add_owner(o)
        source = root / f"{name}.ply"
        write_ply_mesh(source, mesh.vertices, mesh.faces)
        t0 = time.perf_counter()
        issued = embed_file(source, owners, root / "out", settings=settings, repo=repo)
        embed_s = time.perf_counter() - t0
        asset_id = issued[0].asset_id
        neighbour = NEIGHBOUR()
        nsource = root / "neighbour.ply"
        write_ply_mesh(nsource, neighbour.vertices, neighbour.faces)
        embed_file(nsource, ["neighbour-owner"], root / "nout.ply", settings=settings, repo=repo)
        copies = {r.owner_id: read_mesh(r.output) for r in issued}
        rng = np.random.default_rng(seed)

        def scan(case: str, suspect: Mesh, owner: str | None) -> None:
            if only is not None and only not in f"{name} s{seed} {case}":
                return  # the suspect was still made: the cases after it draw the same numbers
            path = root / "suspect.ply"
            write_ply_mesh(path, suspect.vertices, suspect.faces)
            t = time.perf_counter()
            result = scan_file(path, settings=settings, repo=repo)
            row = {"model": name, "seed": seed, "case": case, "owner": owner,
                   "vertices": suspect.n_vertices, "seconds": round(time.perf_counter() - t, 2),
                   **outcome(result, asset_id, owner)}
            rows.append(row)
            print(f"  {name:12s} s{seed} {case:34s} {'ok ' if row['ok'] else 'BAD'} "
                  f"{row['verdict']:8s} log10p {row['log10_p']} {row['seconds']} s", flush=True)

        for i, (case, fn) in enumerate(positive_cases(crops)):
            owner = owners[i % len(owners)]
            doc = copies[owner]
            marked = Mesh.from_arrays(doc.positions, doc.faces)
            scan(case, fn(marked, neighbour, rng), owner)
        foreign = FOREIGN()
        for case, fn in negative_cases():
            scan(case, fn(mesh, neighbour, foreign, rng), None)
        rows.append({"model": name, "seed": seed, "case": "_embed", "seconds": embed_s})
        repo.close()
    return rows


def render(rows: list[dict], argv: str, load: str, modulation: str = DEFAULT_MODULATION) -> str:
    cases = [r for r in rows if r["case"] != "_embed"]
    by_case: dict[str, list[dict]] = defaultdict(list)
    for r in cases:
        by_case[r["case"]].append(r)
    models = sorted({(r["model"], r["seed"]) for r in cases})
    lines = [
        "# Leaks: copies cut, moved, rescaled or put in a scene",
        "",
        f"Command: `{argv}`  ",
        f"Tree: {git_revision()}, {now()}  ",
        f"Machine: {load}  ",
        f"Keys: robust profile, {modulation} modulation",
        "",
        "Each cell: `ok` (positive: owner named at p <= 1e-6, every wrong owner above 1e-2; "
        "negative: no match) or the verdict and log10 p of the best candidate; `r` marks a "
        "candidate read through registration.",
        "",
        "| case | " + " | ".join(f"{m} s{s}" for m, s in models) + " | named |",
        "|---|" + "---|" * (len(models) + 1),
    ]
    for case, rs in by_case.items():
        cells = []
        for m, s in models:
            r = next((x for x in rs if x["model"] == m and x["seed"] == s), None)
            if r is None:
                cells.append("")
            elif r["ok"]:
                cells.append("ok" + (" r" if r["registered"] else ""))
            else:
                cells.append(f"{r['verdict']} {r['log10_p']}" + (" r" if r["registered"] else ""))
        ok = sum(r["ok"] for r in rs)
        lines.append(f"| {case} | " + " | ".join(cells) + f" | {ok}/{len(rs)} |")
    pos = [r for r in cases if r["owner"] is not None]
    neg = [r for r in cases if r["owner"] is None]
    ae = [r for r in pos if not r["case"].startswith("f ")]
    f = [r for r in pos if r["case"].startswith("f ")]
    lines += [
        "",
        f"(a)-(e): owner named in {sum(r['ok'] for r in ae)} of {len(ae)}; "
        f"(f): {sum(r['ok'] for r in f)} of {len(f)}; "
        f"negatives without a match: {sum(r['ok'] for r in neg)} of {len(neg)}.",
        "",
        f"Scan time per case: median {np.median([r['seconds'] for r in cases]):.2f} s, "
        f"max {max(r['seconds'] for r in cases):.2f} s.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", default="blob,rounded_box,box",
                    help="generated shapes and/or shared models (bunny, dragon, horse)")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--owners", type=int, default=3)
    ap.add_argument("--crops", default="20,30,40,50")
    ap.add_argument("--models", action="store_true", help="also the shared models")
    ap.add_argument("--slab", type=float, default=DEFAULT_SLAB,
                    help="ground slab side, in radii")
    ap.add_argument("--out", type=Path, default=HERE / "RESULTS.md")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--bits", type=int, default=None, help="payload (default: the settings')")
    ap.add_argument("--fixed-keys", type=int, default=None, metavar="SEED",
                    help="asset secrets drawn from SEED, not the OS (paired before/after runs: "
                         "the same marks on both trees)")  # fmt: skip
    ap.add_argument("--modulation", choices=MODULATIONS, default=DEFAULT_MODULATION,
                    help="modulation of every key the bench issues (default: the product's); "
                         "with --fixed-keys both modulations get the same secrets")
    ap.add_argument("--only", default=None, metavar="TEXT",
                    help="scan only the cases whose 'model sSEED case' contains TEXT (every "
                         "suspect and key is still drawn, so a case reproduces its full run)")
    args = ap.parse_args(argv)
    if args.fixed_keys is not None:  # bench keys only, never a registry's
        from meshmark.core.keys import AssetKey

        draws = np.random.default_rng(args.fixed_keys)
        AssetKey.new_secret = staticmethod(lambda: draws.bytes(32))  # type: ignore[method-assign]
    global SLAB
    SLAB = args.slab
    load = machine()
    crops = [int(c) for c in args.crops.split(",") if c]
    models: list[tuple[str, Mesh]] = [(s, SHAPES[s]() if s in SHAPES else load_mesh(s))
                                      for s in args.shapes.split(",") if s]  # or a shared model
    named = any(s in MODEL_NAMES for s in args.shapes.split(","))
    if args.models or (os.environ.get("MESHMARK_MODELS") and not named):
        models += [(m, load_mesh(m)) for m in MODEL_NAMES]
    rows: list[dict] = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        for name, mesh in models:
            rows += run_model(name, mesh, seed, args.owners, crops, args.bits, args.only,
                              args.modulation)
    text = render(rows, command_line(), load, args.modulation)
    print(text)
    end = Path("/proc/loadavg").read_text().strip() if Path("/proc/loadavg").exists() else "?"
    print("load average:", end)
    args.out.write_text(text + f"\nLoad average at the end (/proc/loadavg): {end}\n")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
