"""Wang et al. 2010's benchmark attacks through the product's own scan (the registry path).

For each model x seed (and payload): a fresh registry under a temporary home, the model written as
PLY and registered with the real ``embed_file`` for 10 owners at the default SNR (60 dB); the
attacks applied to owner-0's delivered copy (collusion: the vertex average of owners 0..k-1's
copies), each attacked copy written as PLY and given to the real ``scan_file``. A cell is
**named** iff in every seed the best colluder's false-alarm probability is <= 1e-6 and every
other issued owner's is above 1e-2. Beside it: the attacked copy's RMS and Hausdorff (max)
distance to the copy it came from (MeshLab's sampled Hausdorff filter, both ways), relative to
the bounding-box diagonal. Negatives: the unmarked source and every attack of it, scanned
against the same registry: a ``match`` there is a false match.

Seeds: each seed is its own registration (its own key secret, ``sha256(model, bits, seed)``, in
place of ``AssetKey.new_secret``'s random one so a re-run reproduces the keys) and its own noise.
The registries, copies and attacked copies are cached under ``--cache`` (keyed by a hash of the
embedding side's sources), so a change on the reading side re-scans the same files. Every suspect
is scanned twice: as the product reads now, and without the smoothing trend of informed reading
(``informed.TREND_GAIN`` = 0, the reading before it), so the two columns compare the same files.

    python bench/robustness/scan.py --models bunny --seeds 1 --bits 64          # quick look
    python bench/robustness/scan.py --seeds 3 --workers 2 --out /tmp/scan.md    # the full table
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402

common.limit_threads()

import numpy as np  # noqa: E402

SHAPES = {"blob": ("blob", {"subdivisions": 5}), "rounded_box": ("rounded_box", {})}
SHARED = ("bunny", "horse", "dragon")
OWNERS = [f"owner-{i}" for i in range(10)]
MATCH_P = -6.0  # log10 of the product's match threshold
INNOCENT_P = -2.0  # every wrong owner must stay above 1e-2
ATTACKS_64 = [
    "none",
    "noise 0.5 %",
    "noise 1 %",
    "noise 2 %",
    "simplify 90 %",
    "laplacian 10",
    "laplacian 30",
    "laplacian 50",
    "taubin",
    "quantise 8 bits",
    "quantise 7 bits",
    "loop subdivision",
    "midpoint subdivision",
    "isotropic remeshing",
    "SDF re-extraction",
    "collusion 2",
    "collusion 3",
    "collusion 4",
]
ATTACKS_256 = ["none", "collusion 2", "collusion 3", "collusion 4"]
# what decides the marked copies: a change here invalidates the cache
EMBED_SOURCES = [
    "core/robust/embedding.py",
    "core/robust/layout.py",  # the displacement layout (its default decides new keys' copies)
    "core/robust/key.py",
    "core/robust/cells.py",
    "core/robust/analysis.py",
    "core/canonical.py",
    "core/lattice.py",
    "core/quadrature.py",
    "core/kernels.py",
    "pipeline/embed.py",
    "testing/attacks.py",
]


def attack_fn(name: str, seed: int):
    """The attack of row ``name`` (one mesh in, one mesh out); None for collusion and none."""
    from meshmark.testing import attacks as A

    words = name.split()
    if name == "none" or words[0] == "collusion":
        return None
    if words[0] == "noise":
        level = float(words[1]) / 100.0
        return lambda m: A.add_noise(m, level, seed=2009 + seed)
    if words[0] == "simplify":
        return lambda m: A.simplify(m, float(words[1]) / 100.0)
    if words[0] == "laplacian":
        return lambda m: A.laplacian_smooth(m, int(words[1]))
    if words[0] == "quantise":
        return lambda m: A.quantise(m, int(words[1]))
    if words[0] == "taubin" and len(words) > 1:  # "taubin N": N of MeshLab's steps (--attacks)
        return lambda m: A.taubin_smooth(m, int(words[1]))
    return {
        "taubin": A.taubin_smooth,
        "loop subdivision": A.subdivide_loop,
        "midpoint subdivision": A.subdivide_midpoint,
        "isotropic remeshing": A.remesh_isotropic,
        "SDF re-extraction": A.sdf_resample,
    }[name]


def load(model: str):
    if model in SHAPES:
        from meshmark.testing import shapes

        name, kw = SHAPES[model]
        return getattr(shapes, name)(**kw)
    return common.load_mesh(model)


def embed_hash() -> str:
    h = hashlib.sha256()
    for rel in EMBED_SOURCES:
        h.update((common.REPO / rel).read_bytes())
    return h.hexdigest()[:12]


def slug(name: str) -> str:
    return name.replace(" ", "_").replace("%", "pc").replace(".", "p")


def read_copy(path: Path):
    from meshmark.core.mesh import Mesh
    from meshmark.plugins.formats import read_mesh

    doc = read_mesh(path)
    return Mesh.from_arrays(np.asarray(doc.positions, np.float64), np.asarray(doc.faces))


def register(root: Path, model: str, n_bits: int, seed: int, snr_db: float | None = None):
    """The registry of ``root`` (made on first use): settings, repository, {owner: copy path};
    ``snr_db`` another target than the settings' default (``codeword_length.py --snr``)."""
    from meshmark.core.keys import AssetKey
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository
    from meshmark.pipeline.embed import embed_file
    from meshmark.plugins.formats import write_ply_mesh

    settings = load_settings(
        home=root / "home", environ={}, n_bits=n_bits, report_candidates=len(OWNERS),
        target_snr_db=snr_db,
    )
    done = root / "copies.json"
    if done.is_file():
        names = json.loads(done.read_text())
        return settings, open_repository(settings), {k: root / v for k, v in names.items()}
    for stale in ("home", "out", "suspects"):  # an interrupted registration: start again
        shutil.rmtree(root / stale, ignore_errors=True)
    repo = open_repository(settings, create=True)
    for owner in OWNERS:
        repo.add_owner(owner)
    source = root / f"{model}.ply"
    mesh = load(model)
    write_ply_mesh(source, mesh.vertices, mesh.faces)
    secret = hashlib.sha256(f"meshmark bench/robustness/scan {model} {n_bits} {seed}".encode())
    original = AssetKey.new_secret
    AssetKey.new_secret = staticmethod(lambda: secret.digest())  # reproducible keys (docstring)
    try:
        issued = embed_file(source, OWNERS, root / "out", settings=settings, repo=repo)
    finally:
        AssetKey.new_secret = original
    copies = {"source": source, **{r.owner_id: Path(r.output) for r in issued}}
    done.write_text(json.dumps({k: str(v.relative_to(root)) for k, v in copies.items()}))
    return settings, repo, copies


def scan(path: Path, settings, repo, guilty: list[str], reading: str = "trend") -> dict:
    """``scan_file`` of ``path``; ``reading`` "base": without the smoothing trend (how the
    informed reader read before it: ``informed.TREND_GAIN`` = 0 never fits one)."""
    from meshmark.core.robust import informed
    from meshmark.pipeline.scan import scan_file

    saved = informed.TREND_GAIN
    informed.TREND_GAIN = 0.0 if reading == "base" else saved
    try:
        t = time.perf_counter()
        result = scan_file(path, settings=settings, repo=repo)
        seconds = time.perf_counter() - t
    finally:
        informed.TREND_GAIN = saved
    p: dict[str, float] = {}  # each owner's best reading (blind or registered: the verdict's)
    for c in result.candidates:
        p[c.owner_id] = min(p.get(c.owner_id, 0.0), c.score.log10_false_alarm + 0.0)
    owner = min((p.get(o, 0.0) for o in guilty), default=0.0)
    wrong = min((v for o, v in p.items() if o not in guilty), default=0.0)
    best = result.best
    return {
        "verdict": result.verdict,
        "best_owner": best.owner_id if best else None,
        "owner": owner,  # log10 p of the best colluder (0 when no owner is guilty)
        "wrong": wrong,  # log10 p of the most significant innocent
        "named": bool(guilty) and owner <= MATCH_P and wrong > INNOCENT_P,
        "false_match": result.verdict == "match" and (best.owner_id not in guilty),
        "accuracy": best.score.bit_accuracy if best else 0.0,
        "seconds": seconds,
    }


def distance(a, b) -> dict:
    from meshmark.testing.meshlab_metrics import hausdorff_distance

    diag = float(np.linalg.norm(np.ptp(a.vertices, axis=0)))
    h = hausdorff_distance(a, b)
    return {"rms": h["rms"] / diag, "max": h["max"] / diag}


def job(
    model: str, n_bits: int, seed: int, cache: str, attacks: str = "", base: bool = True
) -> dict:
    """``attacks``: a comma list of rows in place of the defaults; ``base``: also scan without
    the smoothing trend."""
    from meshmark.plugins.formats import write_ply_mesh
    from meshmark.testing.attacks import average

    root = Path(cache) / embed_hash() / f"{model}-{n_bits}-s{seed}"
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    settings, repo, copies = register(root, model, n_bits, seed)
    register_s = time.perf_counter() - t0
    rows = []
    try:
        source = read_copy(Path(copies["source"]))
        marked = read_copy(Path(copies[OWNERS[0]]))
        names = attacks.split(",") if attacks else ATTACKS_64 if n_bits == 64 else ATTACKS_256
        for name in names:
            if name.startswith("collusion"):
                colluders = OWNERS[: int(name.split()[1])]
                sides = [("marked", None, colluders)]
            else:
                sides = [("marked", marked, OWNERS[:1]), ("unmarked", source, [])]
            row: dict = {"attack": name}
            for side, mesh, guilty in sides:
                if name == "none":
                    path = Path(copies[OWNERS[0] if side == "marked" else "source"])
                else:
                    path = root / "suspects" / f"{side}-{slug(name)}.ply"
                    if not path.is_file():
                        fn = attack_fn(name, seed)
                        suspect = (
                            average([read_copy(Path(copies[o])) for o in guilty])
                            if fn is None else fn(mesh)
                        )
                        path.parent.mkdir(exist_ok=True)
                        write_ply_mesh(path, suspect.vertices, suspect.faces)
                row[side] = scan(path, settings, repo, guilty)
                if base:
                    row[f"{side}_base"] = scan(path, settings, repo, guilty, "base")
                if side == "marked":
                    suspect = read_copy(path)
                    row["vertices"] = suspect.n_vertices
                    row["distance"] = distance(marked, suspect)
            rows.append(row)
    finally:
        repo.close()
    return {
        "model": model,
        "bits": n_bits,
        "seed": seed,
        "vertices": marked.n_vertices,
        "register_s": register_s,
        "rows": rows,
    }


def render(results: list[dict], wall: float) -> str:
    lines = [
        f"- command: `{common.command_line()}`",
        f"- date: {common.now()}; revision {common.git_revision()}",
        f"- machine: {common.machine()}; wall {wall:.0f} s",
        "- what: `bench/robustness/scan.py`'s docstring. Cell: owner's -log10 p (collusion: best "
        "colluder; worst seed) / most significant innocent's -log10 p (worst seed); RMS / "
        "Hausdorff distance to the attacked copy, % of the bbox diagonal (mean over seeds); "
        "**bold** = named in every seed.",
        "",
    ]
    models = list(dict.fromkeys(r["model"] for r in results))
    seeds = sorted({r["seed"] for r in results})
    for n_bits in sorted({r["bits"] for r in results}):
        sel = [r for r in results if r["bits"] == n_bits]
        names = list(dict.fromkeys(x["attack"] for r in sel for x in r["rows"]))
        present = [m for m in models if any(r["model"] == m for r in sel)]
        lines += [
            f"## {n_bits} bits, 60 dB, {len(seeds)} seed(s), 10 owners",
            "",
            "| attack | " + " | ".join(f"{m} ({_vertices(sel, m)} v)" for m in present) + " |",
            "|---|" + "---|" * len(present),
        ]
        named_total = cells = 0
        for name in names:
            out = []
            for m in present:
                rows = [x for r in sel if r["model"] == m for x in r["rows"] if x["attack"] == name]
                own = -max(x["marked"]["owner"] for x in rows) + 0.0
                wrong = -min(x["marked"]["wrong"] for x in rows) + 0.0
                named = all(x["marked"]["named"] for x in rows)
                rms = 100 * np.mean([x["distance"]["rms"] for x in rows])
                hd = 100 * np.mean([x["distance"]["max"] for x in rows])
                txt = f"{own:.1f} / {wrong:.1f}"
                txt = f"**{txt}**" if named else txt
                if name != "none":
                    txt += f" ({rms:.3f} / {hd:.2f} %)"
                    cells += 1
                    named_total += named
                out.append(txt)
            lines.append(f"| {name} | " + " | ".join(out) + " |")
        false = [
            (r["model"], r["seed"], x["attack"])
            for r in sel
            for x in r["rows"]
            if "unmarked" in x and x["unmarked"]["verdict"] == "match"
        ]
        innocent = [
            (r["model"], r["seed"], x["attack"])
            for r in sel
            for x in r["rows"]
            if x["marked"]["false_match"]
        ]
        n_neg = sum(1 for r in sel for x in r["rows"] if "unmarked" in x)
        worst_neg = 0.0 + max(
            (-x["unmarked"]["wrong"] for r in sel for x in r["rows"] if "unmarked" in x),
            default=0.0,
        )
        base_named = 0 if not all("marked_base" in x for r in sel for x in r["rows"]) else sum(
            all(x["marked_base"]["named"] for r in sel for x in r["rows"]
                if x["attack"] == name and r["model"] == m)
            for name in names if name != "none" for m in present
        )
        if not all("marked_base" in x for r in sel for x in r["rows"]):  # --no-base
            lines += ["", f"Attacked cells named in every seed: {named_total} of {cells}. "
                      f"Negatives: {len(false)} false matches in {n_neg} scans (largest -log10 p "
                      f"of any owner: {worst_neg:.1f}); marked scans naming an innocent: "
                      f"{len(innocent)}.", ""]
            continue
        base_false = sum(
            1 for r in sel for x in r["rows"]
            if "unmarked_base" in x and x["unmarked_base"]["verdict"] == "match"
        )
        lines += [
            "",
            "Without the smoothing trend (`informed.TREND_GAIN` = 0: the reading before it; "
            "same files, same scans), owner / innocent -log10 p, worst seed:",
            "",
            "| attack | " + " | ".join(present) + " |",
            "|---|" + "---|" * len(present),
        ]
        for name in names:
            out = []
            for m in present:
                rows = [x for r in sel if r["model"] == m for x in r["rows"] if x["attack"] == name]
                own = -max(x["marked_base"]["owner"] for x in rows) + 0.0
                wrong = -min(x["marked_base"]["wrong"] for x in rows) + 0.0
                txt = f"{own:.1f} / {wrong:.1f}"
                out.append(f"**{txt}**" if all(x["marked_base"]["named"] for x in rows) else txt)
            lines.append(f"| {name} | " + " | ".join(out) + " |")
        lines += [
            "",
            f"Without the trend: {base_named} of {cells} attacked cells named, {base_false} "
            "false matches on the negatives.",
            "",
            f"Attacked cells named in every seed: {named_total} of {cells}. Negatives (the "
            f"unmarked source and each attack of it, every seed): {len(false)} false matches in "
            f"{n_neg} scans (largest -log10 p of any owner: {worst_neg:.1f}); scans of marked "
            f"copies whose verdict named an innocent: {len(innocent)}.",
            "",
        ]
    return "\n".join(lines)


def _vertices(sel, model):
    return f"{next(r['vertices'] for r in sel if r['model'] == model):,}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="bunny,horse,dragon,blob,rounded_box")
    ap.add_argument("--bits", default="64,256", help="256 bits: collusion rows only")
    ap.add_argument("--collusion-models", default=",".join(SHARED),
                    help="models of the 256-bit (collusion) rows")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default="/tmp/meshmark-bench-robustness")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--attacks", default="", help="comma list of rows in place of the "
                    "defaults (also 'taubin N': N Taubin steps)")
    ap.add_argument("--no-base", action="store_true", help="skip the scans without the trend")
    args = ap.parse_args(argv)
    jobs = []
    for b in map(int, args.bits.split(",")):
        models = args.models.split(",") if b == 64 else args.collusion_models.split(",")
        jobs += [(m, b, s, args.cache, args.attacks, not args.no_base)
                 for m in models for s in range(args.seeds)]
    jobs.sort(key=lambda j: j[1] != 64)  # the long 64-bit jobs first
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(job, *zip(*jobs, strict=True)))
    text = render(results, time.perf_counter() - t0)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
