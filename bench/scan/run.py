"""Scan benchmark: ``scan_file`` time of one 10k-vertex model against registries of growing size.

    /work/venv/bin/python bench/scan/run.py [--sizes 1,100,1000,10000] [--runs 5] [--no-k1]
                                            [--out bench/scan/RESULTS.md] [--json FILE]

One real asset: ``meshmark.testing.shapes.blob(5)`` (10,242 vertices) written as PLY and marked with
the real ``embed_file`` for 10 owners, in a fresh SQLite registry under a temporary home (robust
profile, default settings: 64 bits, 60 dB, ``shortlist_k`` 16). The registry then grows in place
to each size, and at each size the real ``scan_file`` is timed (median of ``--runs`` after one
warm-up, which also refills the shortlist's signature cache that every growth invalidates) on

* ``marked``: one owner's delivered copy, byte for byte (the issued-copy hash lookup finds it);
* ``unmarked``: the source file itself (same shape, so the real asset is shortlisted, no mark);
* ``foreign``: a model never registered, ``blob(5, seed=11)`` (10,242 vertices, another shape
  of the same family, the hardest kind for the fill gate: it fills other blobs' tables nearly
  as their own models do);

and checked once on ``marked+noise``: another owner's copy with uniform noise (0.1 % of the mean
vertex-centroid distance), so the hash no longer matches and only the signature shortlist can
find the asset. Every scan must name the right asset and owner (``no_match`` for the unmarked
file), else the script exits 1. At the largest size the timed scans are repeated with
``shortlist_k`` = 1 for comparison (``--no-k1`` skips), and one scan is profiled with cProfile.

Filler assets (what is synthetic):

* signature: ``shape_signature`` of a generated shape, ``blob(3, seed)`` (642 vertices) with a
  distinct seed per asset (never the real asset's seed 7): the real function on real, varied
  surfaces, so the same range and shape as a real model's signature;
* key: one of a pool of ``KEY_POOL`` real keys, each made by ``api.create_key`` on its own
  generated model ``blob(5, seed)`` (seeds 2000 on; same profile, bits and SNR as the real
  asset), dealt round robin: a real key's cell table follows its own surface, so a suspect it
  was not made for fills it as a different real model would (a fresh secret on the real
  asset's params would give a table that follows no surface, which a scan rejects sooner).
  Fillers sharing a pool key share its secret and codewords, which no timed scan can tell.
  Sealed per asset with the repository's own AES-GCM sealing under the registry's master key;
* 10 issued copies each, owners drawn without replacement from a pool of 50 (which includes the
  10 real owners), payload = ``owner_codeword(secret, owner, n_bits)`` packed as ``ingest`` does.

The first 99 fillers go through the Repository API (``add_asset(..., key_blob=...)`` and
``record_issue``); the Repository has no bulk API, so the rest are inserted in batches of 1,000
through the ORM session ``database.write()`` with the ``db.models`` classes (``Asset``,
``AssetKeyRow`` via ``Repository._seal``, ``IssuedCopy``), then ``invalidate_signatures()``.

Where the time goes: timers wrapped around the functions ``scan_file`` calls (module attributes
patched at run time, pipeline code untouched), in the timed runs themselves.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import hashlib
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey as CoreAssetKey
from meshmark.core.signature import shape_signature
from meshmark.db.models import Asset, IssuedCopy, utcnow
from meshmark.db.repository import Repository, new_asset_id
from meshmark.pipeline import registered as registered_mod
from meshmark.pipeline import scan as scan_mod
from meshmark.pipeline import shortlist as descriptor_shortlist
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file, load_asset_key
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing.shapes import blob

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # bench/common.py

from common import command_line, git_revision, machine, now  # noqa: E402

REAL_OWNERS = [f"owner-{i:02d}" for i in range(10)]
OWNER_POOL = REAL_OWNERS + [f"customer-{i:02d}" for i in range(40)]
OWNERS_PER_ASSET = 10
API_FILLERS = 99  # fillers inserted through the Repository API; the rest in ORM batches
BATCH = 1000
NOISE_LEVEL = 1e-3  # of the mean vertex-centroid distance
MARKED_OWNER = "owner-03"
NOISY_OWNER = "owner-07"
CROPPED_OWNER = "owner-05"
FOREIGN_SEED = 11  # of the never-registered model (the real asset is blob(5) of seed 7)
KEY_POOL = 16  # real keys the fillers are dealt
POOL_SEED = 2000  # of the pool's models
TARGET_RATIO = 2.0


# --------------------------------------------------------------------------- the registry


def payload_hex(codeword: np.ndarray) -> str:
    """As ``ingest`` records it."""
    return np.packbits(codeword.astype(np.uint8), bitorder="little").tobytes().hex()


class Filler:
    """Makes filler assets one by one: signature, key blob, 10 issued copies."""

    def __init__(
        self, pool: list[CoreAssetKey], references: list[tuple[bytes, bytes]], seed: int = 12345
    ) -> None:
        self.pool = pool
        self.references = references
        self.rng = np.random.default_rng(seed)
        self.count = 0
        self.signature_s = 0.0
        self.cached: dict[int, tuple[np.ndarray, int, int]] = _load_signatures()
        self.computed = 0

    def shape(self, shape_seed: int) -> tuple[np.ndarray, int, int]:
        """(signature, vertices, faces) of the filler shape ``blob(3, shape_seed)``: from the
        cache of an earlier run (the same deterministic function of the seed) or computed."""
        if shape_seed in self.cached:
            return self.cached[shape_seed]
        t0 = time.perf_counter()
        mesh = blob(3, seed=shape_seed)
        out = (shape_signature(mesh), mesh.n_vertices, mesh.n_faces)
        self.signature_s += time.perf_counter() - t0
        self.cached[shape_seed] = out
        self.computed += 1
        return out

    def next(self) -> dict:
        i = self.count
        self.count += 1
        shape_seed = 1000 + i  # never 7, the real asset's seed
        signature, n_vertices, n_faces = self.shape(shape_seed)
        key = self.pool[i % len(self.pool)]
        owners = [str(o) for o in self.rng.choice(OWNER_POOL, OWNERS_PER_ASSET, replace=False)]
        return {
            "asset_id": new_asset_id(),
            "source_sha256": hashlib.sha256(f"filler-{i}".encode()).hexdigest(),
            "name": f"filler-{i:05d}.ply",
            "n_vertices": n_vertices,
            "n_faces": n_faces,
            "signature": signature,
            "key": key,
            "reference": self.references[i % len(self.references)],
            "issues": [
                (
                    owner,
                    payload_hex(owner_codeword(key.secret, owner, key.n_bits)),
                    hashlib.sha256(f"filler-{i}/{owner}".encode()).hexdigest(),
                )
                for owner in owners
            ],
        }


SIGNATURE_CACHE = HERE.parents[1] / ".cache" / "bench-scan-filler-signatures.npz"


def _load_signatures() -> dict[int, tuple[np.ndarray, int, int]]:
    """Filler signatures an earlier run computed (``SIGNATURE_CACHE``, untracked), by seed."""
    if not SIGNATURE_CACHE.is_file():
        return {}
    with np.load(SIGNATURE_CACHE) as z:
        columns = (z["seeds"], z["signatures"], z["vertices"], z["faces"])
        return {int(s): (sig, int(v), int(f)) for s, sig, v, f in zip(*columns, strict=True)}


def save_signatures(filler: Filler) -> None:
    """Keep the filler signatures for the next run (they depend on the seed only)."""
    if not filler.computed:
        return
    seeds = sorted(filler.cached)
    SIGNATURE_CACHE.parent.mkdir(parents=True, exist_ok=True)
    np.savez(SIGNATURE_CACHE, seeds=np.array(seeds),
             signatures=np.stack([filler.cached[s][0] for s in seeds]),
             vertices=np.array([filler.cached[s][1] for s in seeds]),
             faces=np.array([filler.cached[s][2] for s in seeds]))


def key_pool(
    n_bits: int, snr_db: float
) -> tuple[list[CoreAssetKey], list[tuple[bytes, bytes]], float]:
    """``KEY_POOL`` real keys of generated models (see the module docstring), the registration
    references of the same models, and the seconds."""
    t0 = time.perf_counter()
    pool, references = [], []
    for j in range(KEY_POOL):
        model = blob(5, seed=POOL_SEED + j)
        analysis = api.analyze(model)
        pool.append(api.create_key(analysis, n_bits, target_snr_db=snr_db))
        references.append(registered_mod.reference_blobs(model))
    return pool, references, time.perf_counter() - t0


def add_through_api(repo: Repository, f: dict) -> None:
    repo.add_asset(
        source_sha256=f["source_sha256"],
        name=f["name"],
        n_vertices=f["n_vertices"],
        n_faces=f["n_faces"],
        signature=f["signature"],
        profile=f["key"].profile,
        n_bits=f["key"].n_bits,
        key_blob=f["key"].to_bytes(),
        asset_id=f["asset_id"],
        reference=f["reference"],
    )
    for owner, payload, out_hash in f["issues"]:
        repo.record_issue(
            asset_id=f["asset_id"],
            owner_id=owner,
            payload_hex=payload,
            output_sha256=out_hash,
            output_path=f"/delivered/{owner}/{f['name']}",
            params={"synthetic": True},
        )


def add_batch(repo: Repository, fillers: list[dict]) -> None:
    """One transaction: assets, then their sealed keys and issued copies (ORM, db.models)."""
    with repo.database.write() as session:
        now_ = utcnow()
        session.add_all(
            Asset(
                id=f["asset_id"],
                source_sha256=f["source_sha256"],
                name=f["name"],
                n_vertices=int(f["n_vertices"]),
                n_faces=int(f["n_faces"]),
                signature=np.asarray(f["signature"], np.float32).tobytes(),
                profile=f["key"].profile,
                n_bits=int(f["key"].n_bits),
                created_at=now_,
            )
            for f in fillers
        )
        session.flush()
        # the repository's own sealing (AES-GCM under the master key, asset id as AAD)
        session.add_all(repo._seal(f["asset_id"], f["key"].to_bytes()) for f in fillers)
        session.add_all(repo._seal_reference(f["asset_id"], *f["reference"]) for f in fillers)
        session.add_all(
            IssuedCopy(
                asset_id=f["asset_id"],
                owner_id=owner,
                payload_hex=payload,
                output_sha256=out_hash,
                output_path=f"/delivered/{owner}/{f['name']}",
                params={"synthetic": True},
                issued_at=now_,
            )
            for f in fillers
            for owner, payload, out_hash in f["issues"]
        )
    repo.database.invalidate_signatures()


def grow(repo: Repository, filler: Filler, target: int) -> float:
    """Add fillers until the registry holds ``target`` assets; returns the seconds it took."""
    t0 = time.perf_counter()
    missing = target - repo.count_assets()
    while missing > 0 and filler.count < API_FILLERS:
        add_through_api(repo, filler.next())
        missing -= 1
    while missing > 0:
        n = min(BATCH, missing)
        add_batch(repo, [filler.next() for _ in range(n)])
        missing -= n
    assert repo.count_assets() == target, (repo.count_assets(), target)
    return time.perf_counter() - t0


# --------------------------------------------------------------------------- the files


def make_files(root: Path, settings: Settings, repo: Repository) -> tuple[dict, str, CoreAssetKey]:
    mesh = blob(5)
    source = root / "models" / "blob.ply"
    write_ply_mesh(source, mesh.vertices, mesh.faces)
    t0 = time.perf_counter()
    issued = embed_file(source, REAL_OWNERS, root / "out", settings=settings, repo=repo)
    print(
        f"  embed_file: {mesh.n_vertices} vertices, {len(issued)} owners, "
        f"{time.perf_counter() - t0:.1f} s",
        flush=True,
    )
    asset_id = issued[0].asset_id
    by_owner = {r.owner_id: r.output for r in issued}

    noisy = root / "suspects" / "noisy.ply"
    doc = read_mesh(by_owner[NOISY_OWNER])
    V = np.asarray(doc.positions, np.float64)
    amplitude = NOISE_LEVEL * np.mean(np.linalg.norm(V - V.mean(axis=0), axis=1))
    V = V + np.random.default_rng(3).uniform(-amplitude, amplitude, V.shape)
    write_ply_mesh(noisy, V, doc.faces)
    cropped = root / "suspects" / "crop30-reposed.ply"
    doc = read_mesh(by_owner[CROPPED_OWNER])
    write_ply_mesh(cropped, *crop_and_repose(np.asarray(doc.positions, np.float64), doc.faces))
    foreign = root / "suspects" / "foreign.ply"
    other = blob(5, seed=FOREIGN_SEED)
    write_ply_mesh(foreign, other.vertices, other.faces)
    files = {
        "marked": (by_owner[MARKED_OWNER], MARKED_OWNER),
        "marked+noise": (noisy, NOISY_OWNER),
        "crop30+repose": (cropped, CROPPED_OWNER),
        "unmarked": (source, None),
        "foreign": (foreign, None),
    }
    return files, asset_id, load_asset_key(repo, asset_id)


def crop_and_repose(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """30 % of the vertices cut away by a fixed oblique plane, then a rotation, scale 2.5 and a
    move of ten radii (seeded): what only the registration stage can read."""
    d = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    h = V @ d
    keep = h >= np.quantile(h, 0.3)
    faces = np.asarray(F)[keep[np.asarray(F)].all(axis=1)]
    used = np.unique(faces)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    q, r = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:  # a rotation, not a mirror image
        q[:, 0] = -q[:, 0]
    c = V.mean(axis=0)
    radius = float(np.max(np.linalg.norm(V - c, axis=1)))
    moved = 2.5 * (V[used] - c) @ q.T + c + 10.0 * radius * np.array([0.6, -0.8, 0.0])
    return moved, remap[faces]


# --------------------------------------------------------------------------- timing


class PhaseTimers:
    """Timers around the phases of ``scan_file``, patched into the modules it calls."""

    # (module, attribute, phase)
    TARGETS = [
        (scan_mod, "sha256_file", "hash file"),
        (scan_mod, "_read_analysis_mesh", "read + weld"),
        (scan_mod, "_shortlist", "shortlist"),
        (api, "analyze", "analysis"),
        (scan_mod, "owner_codeword", "codewords"),
        (api, "detect", "key tests (detect)"),
        (scan_mod, "_audit", "audit write"),
        (registered_mod, "describe", "describe suspect"),
        (descriptor_shortlist, "shortlist", "descriptor shortlist"),
        (registered_mod, "hypotheses", "register (+ analyse each alignment)"),
    ]
    NESTED = [(scan_mod, "shape_signature", "  of which signature")]
    REPO_METHODS = [
        ("owners_of_assets", "plan (owners)"),
        ("sealed_keys", "key load (decrypt)"),
        ("open_key", "key load (decrypt)"),
        ("sealed_references", "reference load (decrypt)"),
        ("open_reference", "reference load (decrypt)"),
    ]

    def __init__(self, repo: Repository) -> None:
        self.repo = repo
        self.totals: dict[str, float] = defaultdict(float)
        self.saved: list = []

    def _wrap(self, fn, phase):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.totals[phase] += time.perf_counter() - t0

        return timed

    @contextlib.contextmanager
    def installed(self):
        for module, name, phase in self.TARGETS + self.NESTED:
            fn = getattr(module, name)
            self.saved.append((module, name, fn))
            setattr(module, name, self._wrap(fn, phase))
        for name, phase in self.REPO_METHODS:
            fn = getattr(self.repo, name)
            self.saved.append((self.repo, name, None))
            setattr(self.repo, name, self._wrap(fn, phase))
        try:
            yield self
        finally:
            for obj, name, fn in reversed(self.saved):
                if fn is None:
                    delattr(obj, name)  # back to the class's method
                else:
                    setattr(obj, name, fn)
            self.saved.clear()

    def take(self) -> dict[str, float]:
        out = dict(self.totals)
        self.totals.clear()
        return out


def check(result, asset_id: str, owner: str | None) -> str | None:
    """None if the scan says what it should, else what went wrong."""
    best = result.best
    if owner is None:
        if result.verdict != "no_match":
            return f"unmarked file gave {result.verdict} ({best.asset_id}/{best.owner_id})"
        return None
    if result.verdict != "match" or best is None:
        return (
            f"no match (best {best.asset_id if best else None}/{best.owner_id if best else None})"
        )
    if (best.asset_id, best.owner_id) != (asset_id, owner):
        return f"named {best.asset_id}/{best.owner_id}, expected {asset_id}/{owner}"
    return None


def time_scans(path: Path, settings: Settings, repo: Repository, runs: int, expect) -> dict:
    """Warm-up, then ``runs`` timed scans (wall and process CPU), phase timers installed.

    The phase timers cost a few microseconds per scan (a perf_counter pair per wrapped call)
    against scans of a second or more, so the timed runs and the breakdown are the same runs.
    """
    errors = []
    timers = PhaseTimers(repo)
    walls, cpus, per_run = [], [], []
    with timers.installed():
        result = scan_mod.scan_file(path, settings=settings, repo=repo)  # warm-up
        timers.take()
        if (e := check(result, *expect)) is not None:
            errors.append("warm-up: " + e)
        for _ in range(runs):
            c0, t0 = time.process_time(), time.perf_counter()
            result = scan_mod.scan_file(path, settings=settings, repo=repo)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            phases = timers.take()
            phases["total"] = walls[-1]
            per_run.append(phases)
            if (e := check(result, *expect)) is not None:
                errors.append(e)
    best = result.best
    return {
        "median_s": statistics.median(walls),
        "min_s": min(walls),
        "max_s": max(walls),
        "times_s": walls,
        "cpu_median_s": statistics.median(cpus),
        "assets_tested": result.assets_tested,
        "pairs_tested": result.pairs_tested,
        "verdict": result.verdict,
        "best": f"{best.owner_id}" if best else None,
        "best_log10_p": best.score.log10_false_alarm if best else None,
        "real_asset_rank": None,
        "errors": errors,
        # the phases of the run whose total is the median, so that they add up
        "phases": sorted(per_run, key=lambda run: run["total"])[len(per_run) // 2],
    }


def verify_once(path: Path, settings: Settings, repo: Repository, expect) -> dict:
    """One untimed scan, checked."""
    t0 = time.perf_counter()
    result = scan_mod.scan_file(path, settings=settings, repo=repo)
    best = result.best
    return {
        "wall_s": time.perf_counter() - t0,
        "assets_tested": result.assets_tested,
        "pairs_tested": result.pairs_tested,
        "verdict": result.verdict,
        "best": best.owner_id if best else None,
        "best_log10_p": best.score.log10_false_alarm if best else None,
        "error": check(result, *expect),
    }


def shortlist_rank(repo: Repository, path: Path, asset_id: str, k: int) -> int | None:
    """Where the real asset lands in the signature shortlist (1 = nearest), None if absent."""
    mesh = scan_mod._read_analysis_mesh(path, _SETTINGS[0])
    ids = repo.shortlist(shape_signature(mesh), k)
    return ids.index(asset_id) + 1 if asset_id in ids else None


def descriptor_rank(repo: Repository, path: Path, asset_id: str) -> int | None:
    """Where the real asset lands in the partial-match (descriptor) shortlist, None if absent
    from its ``REGISTRATION_K``."""
    features = registered_mod.describe(scan_mod._read_analysis_mesh(path, _SETTINGS[0]))
    if features is None:
        return None
    ids = [a for a, _ in descriptor_shortlist.shortlist(
        repo, features.descriptors, registered_mod.REGISTRATION_K
    )]
    return ids.index(asset_id) + 1 if asset_id in ids else None


_SETTINGS: list[Settings] = []


def index_costs(repo: Repository) -> dict:
    """Seconds to bring the descriptor index up to date after a growth (open the new rows,
    train the lists if due, store it sealed), and to load it as a fresh process does (one row,
    one decryption, nothing else opened); its size."""
    t0 = time.perf_counter()
    index = descriptor_shortlist.descriptor_index(repo)
    update_s = time.perf_counter() - t0
    repo.database.descriptor_index = None
    t0 = time.perf_counter()
    index = descriptor_shortlist.descriptor_index(repo)
    load_s = time.perf_counter() - t0
    stored = repo.load_descriptor_index()
    return {
        "update_s": update_s, "load_s": load_s, "descriptors": index.size,
        "lists": 0 if index.centroids is None else len(index.centroids),
        "stored_bytes": 0 if stored is None else len(stored),
    }


WHOLE_RUNS = 3  # whole-process scans per file (median and min reported)


def whole_process(path: Path, home: Path) -> dict:
    """``WHOLE_RUNS`` ``meshmark scan FILE`` runs, each in its own process, against the bench's
    registry; and as many ``meshmark --help`` (the interpreter and CLI start-up alone)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(home)
    walls, floors, run = [], [], None
    for _ in range(WHOLE_RUNS):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", "--help"], env=env,
                       capture_output=True, text=True, timeout=900)
        floors.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", "scan", str(path)],
                             env=env, capture_output=True, text=True, timeout=900)
        walls.append(time.perf_counter() - t0)
    assert run is not None
    out = (run.stdout.strip().splitlines() or [""])[0]
    return {"wall_s": statistics.median(walls), "min_s": min(walls), "times_s": walls,
            "startup_s": statistics.median(floors), "returncode": run.returncode,
            "first_line": out[:120], "stderr": run.stderr.strip()[-300:]}


def profile_scan(path, settings, repo) -> tuple[str, str]:
    """(cumulative top 25, own-time top 12) of one scan."""
    profiler = cProfile.Profile()
    profiler.enable()
    scan_mod.scan_file(path, settings=settings, repo=repo)
    profiler.disable()
    texts = []
    for order, n in (("cumulative", 25), ("tottime", 12)):
        out = io.StringIO()
        pstats.Stats(profiler, stream=out).strip_dirs().sort_stats(order).print_stats(n)
        texts.append(out.getvalue())
    return texts[0], texts[1]


# --------------------------------------------------------------------------- report

PHASE_ORDER = [
    "hash file",
    "read + weld",
    "shortlist",
    "  of which signature",
    "plan (owners)",
    "key load (decrypt)",
    "analysis",
    "codewords",
    "key tests (detect)",
    "describe suspect",
    "descriptor shortlist",
    "register (+ analyse each alignment)",
    "reference load (decrypt)",
    "audit write",
]


def fmt_ms(s: float) -> str:
    return f"{1000 * s:,.0f}" if s >= 0.1 else f"{1000 * s:.1f}"


def _verdict(r: dict) -> str:
    if not r["best"]:
        return r["verdict"]
    return f"{r['verdict']} ({r['best']}, {r['best_log10_p']:.1f})"


def _ok(errors) -> str:
    if not errors:
        return "yes"
    return "NO: " + ("; ".join(errors) if isinstance(errors, list) else errors)


def _profile_table(listing: str) -> list[str]:
    """The function rows of a pstats listing, as a code block."""
    body = listing.splitlines()
    first = next(i for i, line in enumerate(body) if line.strip().startswith("ncalls"))
    return ["```", *[line.rstrip() for line in body[first:] if line.strip()], "```"]


def _setup(meta: dict, sizes: list[int]) -> list[str]:
    grown = " -> ".join(f"{s:,}" for s in sizes)
    return [
        "## Setup",
        "",
        f"- Model: `meshmark.testing.shapes.blob(5)`, {meta['n_vertices']:,} vertices / "
        f"{meta['n_faces']:,} faces, written as PLY and marked with the real `embed_file` for "
        f"10 owners (robust profile, {meta['n_bits']} bits, {meta['snr']:g} dB) in a fresh "
        "SQLite registry under a temporary home (real master key, Alembic schema).",
        f"- One registry grown in place {grown} assets, 10 issued copies per asset; default "
        f"settings, `shortlist_k` = {meta['shortlist_k']}.",
        "- Filler assets: signature = `shape_signature` of a generated shape `blob(3, seed)` "
        "(642 vertices, a distinct seed per asset, never the real asset's seed 7): the real "
        f"function on real surfaces, not random CDFs. Key = one of {KEY_POOL} real keys made by "
        f"`api.create_key` on generated models `blob(5, seed)` (seeds {POOL_SEED} on; "
        f"{meta.get('pool_s', 0):.1f} s), dealt round robin, so a key's cell table follows a "
        "real surface and a suspect it was not made for fills it as another real model would; "
        "sealed per asset by the repository's AES-GCM sealing. Owners: "
        "10 of a pool of 50 (which includes the 10 real owners); payload "
        "`owner_codeword(secret, owner, n_bits)` packed like `ingest`. The first 99 fillers go "
        "through `Repository.add_asset(..., key_blob=...)` + `record_issue`; the Repository has "
        "no bulk API, so the rest are inserted in batches of 1,000 through the ORM session "
        "`database.write()` with the `db.models` classes `Asset`, `AssetKeyRow` (sealed with "
        "`Repository._seal`) and `IssuedCopy`, then `database.invalidate_signatures()`.",
        f"- Timed files: **marked** = {MARKED_OWNER}'s delivered copy byte for byte (the "
        "issued-copy hash lookup also finds it); **unmarked** = the source file (same shape, so "
        "the real asset is shortlisted, but no mark); **foreign** = a model never registered, "
        f"`blob(5, seed={FOREIGN_SEED})` (another shape of the same family, so it fills the "
        "shortlisted keys' tables nearly as their own models do, and its real asset's rank is "
        "None: it has none). Each: one warm-up "
        "(which also reloads the "
        f"shortlist's signature cache), then the median of {meta['runs']} `scan_file` calls "
        "(wall clock, including the audit-log write; process CPU time beside it because other "
        "jobs shared the 2 cores, see the load averages). Phase timers are wrapped around the "
        "functions `scan_file` calls (patched at run time, pipeline code untouched) in the same "
        "runs; they cost microseconds.",
        f"- Checked at every size: **marked+noise** = {NOISY_OWNER}'s copy with uniform noise "
        f"({NOISE_LEVEL:.1%} of the mean vertex-centroid distance), so the hash no longer "
        "matches and only the signature shortlist can find the asset; one scan per size.",
    ]


def _ratio_table(rows: dict, files: list[str], lo: int, mid: int | None, hi: int) -> list[str]:
    head = ["file", f"t({lo:,}) ms"]
    if mid:
        head.append(f"t({mid:,}) ms")
    head += [f"t({hi:,}) ms", f"**t({hi:,}) / t({lo:,})**"]
    if mid:
        head.append(f"t({hi:,}) / t({mid:,})")
    head += ["same ratio(s), CPU time", f"target <= {TARGET_RATIO:g}x"]
    out = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 2) + "---|"]
    for name in files:
        wall = {s: rows[s][name]["median_s"] for s in (lo, mid, hi) if s}
        cpu = {s: rows[s][name]["cpu_median_s"] for s in (lo, mid, hi) if s}
        ratio = wall[hi] / wall[lo]
        cells = [name, fmt_ms(wall[lo])]
        if mid:
            cells.append(fmt_ms(wall[mid]))
        cells += [fmt_ms(wall[hi]), f"**{ratio:.1f}**"]
        if mid:
            cells.append(f"{wall[hi] / wall[mid]:.2f}")
        cpu_cell = f"{cpu[hi] / cpu[lo]:.1f}"
        if mid:
            cpu_cell += f" / {cpu[hi] / cpu[mid]:.2f}"
        cells += [cpu_cell, "met" if ratio <= TARGET_RATIO else "**NOT met**"]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _phase_table(rows: dict, sizes: list[int], files: list[str]) -> list[str]:
    cols = [(s, f) for s in sizes for f in files]
    out = [
        "| phase | " + " | ".join(f"{s:,} / {f}" for s, f in cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for phase in [*PHASE_ORDER, "other", "total"]:
        vals = []
        for s, f in cols:
            p = rows[s][f]["phases"]
            if phase == "other":
                v = p["total"] - sum(p.get(k, 0.0) for k in PHASE_ORDER if not k.startswith(" "))
            else:
                v = p.get(phase, 0.0)
            vals.append(fmt_ms(v))
        out.append(f"| {phase} | " + " | ".join(vals) + " |")
    return out


def render(meta: dict, rows: dict, noisy: dict, k1: dict, build: dict, prof: str):
    sizes = sorted(rows)
    files = list(rows[sizes[0]])
    lo, hi = sizes[0], sizes[-1]
    mid = 100 if 100 in rows and hi != 100 else None
    lines = [
        "# bench/scan: scan time against the registry size",
        "",
        f"Command: `{meta['command']}` (from the repository root, with "
        f"`{meta.get('python', '/work/venv/bin/python')}`)  ",
        f"Date: {meta['date']}, revision {meta['revision']} (plus this script)  ",
        f"Machine: {meta['machine']}; at the end {meta['load_end']}  ",
        f"Total runtime: {meta['runtime_s']:.0f} s",
        "",
        *_setup(meta, sizes),
        "",
        "## Results",
        "",
        "| assets | file | median ms (wall) | min-max ms | median CPU ms | assets tested | "
        "pairs tested | verdict (best owner, log10 p) | real asset's shortlist rank | "
        "descriptor shortlist rank | correct |",
        "|---:|---|---:|---:|---:|---:|---:|---|---:|---:|---|",
    ]
    for size in sizes:
        for name in files:
            r = rows[size][name]
            lines.append(
                f"| {size:,} | {name} | {fmt_ms(r['median_s'])} | "
                f"{fmt_ms(r['min_s'])}-{fmt_ms(r['max_s'])} | {fmt_ms(r['cpu_median_s'])} | "
                f"{r['assets_tested']} | {r['pairs_tested']} | {_verdict(r)} | "
                f"{r['real_asset_rank']} | {r.get('descriptor_rank')} | {_ok(r['errors'])} |"
            )
    lines += [
        "",
        f"crop30+repose: {CROPPED_OWNER}'s copy, 30 % cut away by an oblique plane, rotated, "
        "scaled 2.5x and moved ten radii: the blind search reads nothing, the registration "
        "stage (descriptor shortlist of at most "
        f"{registered_mod.REGISTRATION_K}, register, read) must name the owner. Filler assets "
        f"carry the registration references of the {KEY_POOL} key-pool models (dealt with "
        "their keys, sealed like them), so the descriptor index holds as many descriptors as "
        "distinct references would; identical sets share their votes, so the real asset's "
        "rank is against look-alike blobs that each count once per pool model.",
        "",
        f"marked+noise, one scan per size (must name {NOISY_OWNER}):",
        "",
        "| assets | wall ms | assets tested | pairs tested | verdict (best owner, log10 p) "
        "| real asset's shortlist rank | correct |",
        "|---:|---:|---:|---:|---|---:|---|",
    ]
    for size in sizes:
        r = noisy[size]
        lines.append(
            f"| {size:,} | {fmt_ms(r['wall_s'])} | {r['assets_tested']} | {r['pairs_tested']} | "
            f"{_verdict(r)} | {r['real_asset_rank']} | {_ok(r['error'])} |"
        )
    lines += ["", "## Ratio", "", *_ratio_table(rows, files, lo, mid, hi)]
    lines += [
        "",
        "## Where the time goes (ms, the timed run with the median total)",
        "",
        "`shortlist` = shape signature + `Repository.shortlist` (cache-stamp query, L2 over the "
        "signature matrix) + the issued-copy hash lookup. `plan` = `Repository.owners_of_assets`, "
        "one query for the whole shortlist; `key load` = `Repository.sealed_keys`, one query for "
        "the shortlist, and `Repository.open_key`, an AES-GCM decryption per key tested (the "
        "JSON parse of each is in `other`). `key tests (detect)` = `api.detect` per "
        "shortlisted asset: one robust `read_pose` of the whole suspect per pose hypothesis, "
        "and the scoring of every owner.",
        "",
        *_phase_table(rows, sizes, files),
    ]
    if k1:
        lines += [
            "",
            f"## Same scans at {hi:,} assets with `shortlist_k` = 1",
            "",
            "What the ratio would be if only the nearest asset were tested (a comparison, not a "
            "recommendation: a shortlist of one gives up recall on attacked copies whose "
            "signature has drifted).",
            "",
            "| file | median ms | median CPU ms | assets tested | pairs tested | verdict "
            f"| t / t({lo:,}) | correct |",
            "|---|---:|---:|---:|---:|---|---:|---|",
        ]
        for name, r in k1.items():
            lines.append(
                f"| {name} | {fmt_ms(r['median_s'])} | {fmt_ms(r['cpu_median_s'])} | "
                f"{r['assets_tested']} | {r['pairs_tested']} | {_verdict(r)} | "
                f"{r['median_s'] / rows[lo][name]['median_s']:.2f} | {_ok(r['errors'])} |"
            )
    lines += ["", f"## cProfile of one marked scan at {hi:,} assets (top by own time)", ""]
    lines += _profile_table(prof)
    if meta.get("crop_profile"):
        lines += ["", f"## cProfile of one crop30+repose scan at {hi:,} assets (top 25 by "
                  "cumulative time)", ""]
        lines += _profile_table(meta["crop_profile"])
    lines += ["", "## Building the registries", "", "| grown to | seconds |", "|---:|---:|"]
    lines += [f"| {size:,} | {build[size]:.1f} |" for size in sizes]
    if meta.get("index_cost"):
        lines += [
            "", "Descriptor index after each growth (`pipeline.shortlist.descriptor_index`): "
            "brought up to date (the new rows opened, the lists trained when due, stored "
            "sealed), then loaded as a fresh process loads it (one row, one decryption):", "",
            "| assets | descriptors | lists | stored bytes | update s | fresh-process load s |",
            "|---:|---:|---:|---:|---:|---:|",
        ]
        for size, c in meta["index_cost"].items():
            lines.append(f"| {int(size):,} | {c['descriptors']:,} | {c['lists']:,} | "
                         f"{c['stored_bytes']:,} | {c['update_s']:.2f} | {c['load_s']:.2f} |")
    if meta.get("whole"):
        lines += ["", f"## Whole process: `meshmark scan FILE` in its own process "
                  f"({WHOLE_RUNS} runs each, alternated with `meshmark --help`, the start-up)", "",
                  "| assets | file | median wall s | min s | `--help` median s | exit code | "
                  "first line of the output |", "|---:|---|---:|---:|---:|---:|---|"]
        for size, per in meta["whole"].items():
            for name, w in per.items():
                line = w["first_line"].split(":", 1)[-1].strip()
                lines.append(f"| {int(size):,} | {name} | {w['wall_s']:.2f} | {w['min_s']:.2f} | "
                             f"{w['startup_s']:.2f} | {w['returncode']} | `{line}` |")
    lines += [
        "",
        f"Real asset (`embed_file`, 10 owners): {meta['ingest_s']:.1f} s. Filler signatures "
        f"(`blob(3)` + `shape_signature`): {meta['signature_s']:.1f} s of the growth in all"
        + (f" ({meta['signatures_cached']:,} of them read from an earlier run's cache, "
           "`.cache/bench-scan-filler-signatures.npz`: the same function of the seed)"
           if meta.get("signatures_cached") else "") + ".",
        "",
    ]
    ratios = {f: rows[hi][f]["median_s"] / rows[lo][f]["median_s"] for f in files}
    return "\n".join(lines), ratios


def _line(name: str, r: dict) -> str:
    return (
        f"  {name:13s} {fmt_ms(r['median_s']):>7s} ms (cpu {fmt_ms(r['cpu_median_s'])})  "
        f"assets {r['assets_tested']:3d} pairs {r['pairs_tested']:4d}  {_verdict(r)} "
        f"rank {r['real_asset_rank']} descriptor rank {r.get('descriptor_rank')}"
        + (f"  ERRORS {r['errors']}" if r["errors"] else "")
    )


# sections of --out this script does not write: crawl.py's, and hand-written notes
KEPT_SECTIONS = ("<!-- notes: begin -->", "<!-- bench/scan/crawl.py: begin -->")


def write_keeping_sections(path: Path, text: str) -> None:
    """Write ``text`` to ``path``, keeping from an existing file the sections other scripts
    own (``crawl.py``'s), so that a re-run does not drop them."""
    old = path.read_text() if path.is_file() else ""
    at = sorted(old.index(m) for m in KEPT_SECTIONS if m in old)
    kept = [old[at[0]:]] if at else []  # from the first kept section to the end
    body = text.rstrip("\n") + "".join("\n\n" + k for k in kept)
    path.write_text(body if body.endswith("\n") else body + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1,100,1000,10000")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--no-k1", action="store_true", help="skip the shortlist_k = 1 comparison")
    ap.add_argument("--out", type=Path, default=None, help="write the markdown here")
    ap.add_argument("--json", type=Path, default=None, help="write the raw numbers here")
    args = ap.parse_args(argv)
    sizes = sorted({int(s) for s in args.sizes.split(",")})
    if sizes[0] != 1:
        ap.error("the sizes must start at 1 (the ratio is against the 1-asset registry)")
    start = time.perf_counter()
    meta = {
        "command": command_line(),
        "date": now(),
        "machine": machine(),
        "revision": git_revision(),
        "runs": args.runs,
        "python": sys.executable,
    }
    rows: dict[int, dict] = {}
    noisy: dict[int, dict] = {}
    k1: dict[str, dict] = {}
    build: dict[int, float] = {}
    index_cost: dict[int, dict] = {}
    whole: dict[int, dict] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-bench-scan-") as tmp:
        root = Path(tmp)
        settings = load_settings(home=root / "home", environ={})
        _SETTINGS.append(settings)
        repo = open_repository(settings, create=True)
        try:
            for owner in OWNER_POOL:
                repo.add_owner(owner)
            print("real asset:", flush=True)
            t0 = time.perf_counter()
            files, asset_id, real_key = make_files(root, settings, repo)
            meta["ingest_s"] = time.perf_counter() - t0
            source_doc = read_mesh(files["unmarked"][0])
            meta.update(
                n_vertices=len(source_doc.positions),
                n_faces=len(source_doc.faces),
                n_bits=real_key.n_bits,
                snr=settings.target_snr_db,
                shortlist_k=settings.shortlist_k,
            )
            timed = {k: files[k] for k in ("marked", "unmarked", "foreign", "crop30+repose")}
            pool, references, meta["pool_s"] = key_pool(real_key.n_bits, settings.target_snr_db)
            print(f"  key pool: {KEY_POOL} keys and references in {meta['pool_s']:.1f} s",
                  flush=True)
            filler = Filler(pool, references)
            for size in sizes:
                build[size] = grow(repo, filler, size)
                save_signatures(filler)
                print(f"{size} assets (grown in {build[size]:.1f} s):", flush=True)
                index_cost[size] = index_costs(repo)
                print(f"  descriptor index: {index_cost[size]}", flush=True)
                rows[size] = {}
                for name, (path, owner) in timed.items():
                    r = time_scans(path, settings, repo, args.runs, (asset_id, owner))
                    r["real_asset_rank"] = shortlist_rank(
                        repo, path, asset_id, settings.shortlist_k
                    )
                    r["descriptor_rank"] = descriptor_rank(repo, path, asset_id)
                    rows[size][name] = r
                    print(_line(name, r), flush=True)
                path, owner = files["marked+noise"]
                r = verify_once(path, settings, repo, (asset_id, owner))
                r["real_asset_rank"] = shortlist_rank(repo, path, asset_id, settings.shortlist_k)
                noisy[size] = r
                whole[size] = {}
                for name in ("marked", "crop30+repose", "unmarked"):
                    whole[size][name] = w = whole_process(files[name][0], root / "home")
                    print(f"  whole process {name}: {w['wall_s']:.2f} s (min {w['min_s']:.2f}, "
                          f"--help {w['startup_s']:.2f}), exit {w['returncode']}", flush=True)
                status = "ok" if r["error"] is None else "ERROR " + r["error"]
                print(
                    f"  {'marked+noise':13s} {fmt_ms(r['wall_s']):>7s} ms (1 run)  "
                    f"{_verdict(r)} rank {r['real_asset_rank']}  {status}",
                    flush=True,
                )
            if not args.no_k1:
                narrow = settings.with_overrides(shortlist_k=1)
                print(f"{sizes[-1]} assets, shortlist_k = 1:", flush=True)
                for name, (path, owner) in timed.items():
                    k1[name] = r = time_scans(path, narrow, repo, args.runs, (asset_id, owner))
                    r["real_asset_rank"] = shortlist_rank(repo, path, asset_id, 1)
                    print(_line(name, r), flush=True)
            meta["signature_s"] = filler.signature_s
            meta["signatures_cached"] = filler.count - filler.computed
            cumulative, tottime = profile_scan(files["marked"][0], settings, repo)
            print(f"\ncProfile of one marked scan at {sizes[-1]} assets (cumulative):")
            print(cumulative)
            crop_cumulative, crop_tottime = profile_scan(files["crop30+repose"][0], settings, repo)
            print(f"\ncProfile of one crop30+repose scan at {sizes[-1]} assets (cumulative):")
            print(crop_cumulative)
            meta["crop_profile"] = crop_cumulative
        finally:
            repo.close()
    meta["runtime_s"] = time.perf_counter() - start
    load = os.getloadavg()
    meta["load_end"] = f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}"
    meta["index_cost"], meta["whole"] = index_cost, whole
    text, ratios = render(meta, rows, noisy, k1, build, tottime)
    print(text)
    if args.out:
        write_keeping_sections(args.out, text)
        print(f"wrote {args.out}")
    if args.json:
        raw = {
            "meta": meta,
            "rows": {str(k): v for k, v in rows.items()},
            "noisy": {str(k): v for k, v in noisy.items()},
            "k1": k1,
            "build_s": {str(k): v for k, v in build.items()},
            "ratios": ratios,
        }
        args.json.write_text(json.dumps(raw, indent=1))
    wrong = [(s, f) for s in rows for f in rows[s] if rows[s][f]["errors"]]
    wrong += [(s, "marked+noise") for s in noisy if noisy[s]["error"] is not None]
    wrong += [(f"{sizes[-1]} k=1", f) for f in k1 if k1[f]["errors"]]
    if wrong:
        print(f"WRONG RESULTS at {wrong}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
