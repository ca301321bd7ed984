"""Scan benchmark: ``scan_file`` time of one 10k-vertex model against registries of growing size.

    /work/venv/bin/python bench/scan/run.py [--sizes 1,100,1000,10000] [--runs 5]
                                            [--out bench/scan/RESULTS.md]

One real asset: ``meshmark.core.shapes.blob(5)`` (10,242 vertices) written as PLY and marked with
the real ``ingest_file`` for 10 owners, in a fresh SQLite registry under a temporary home (robust
profile, default settings: 64 bits, 60 dB, ``shortlist_k`` 16). The registry then grows to each
size in turn with filler assets, and at each size three files are scanned with the real
``scan_file``: median of ``--runs`` runs after one warm-up (the warm-up also fills the shortlist's
signature cache, which every size change invalidates):

* ``marked``: one owner's delivered copy, byte for byte (the issued-copy hash lookup finds it);
* ``marked+noise``: another owner's copy with uniform noise (0.1 % of the mean vertex-centroid
  distance): the hash no longer matches, the signature shortlist has to find the asset;
* ``unmarked``: the source file itself (same shape, so the real asset is shortlisted, no mark).

Every timed run must name the right asset and owner (or give ``no_match`` for the unmarked file),
else the script exits 1.

Filler assets (what is synthetic):

* signature: ``shape_signature`` of a generated shape, ``blob(3, seed)`` (642 vertices) with a
  distinct seed per asset (never the real asset's seed 7), i.e. the real function on real, varied
  surfaces, same range and shape as a real model's signature;
* key: the real asset's decrypted ``AssetKey`` with a fresh 32-byte secret per filler (same
  profile, n_bits and synchronisation params, so ``detect`` costs what a real key costs; a fresh
  secret so fillers do not share the real owners' codewords), sealed per asset with the
  repository's own AES-GCM sealing under the registry's master key;
* 10 issued copies each, owners drawn without replacement from a pool of 50 (which includes the
  10 real owners), payload = ``owner_codeword(secret, owner, n_bits)`` packed as ``ingest`` does.

The first 99 fillers go through the Repository API (``add_asset(..., key_blob=...)`` and
``record_issue``); the Repository has no bulk API, so the remaining ones are inserted in batches
through the ORM session ``registry.write()`` with the ``db.models`` classes (``Asset``,
``AssetKey``, ``IssuedCopy``), then ``invalidate_signatures()``.

Where the time goes: after the timed runs, the same scans are repeated with timers wrapped around
the phases of ``scan_file`` (module attributes patched at run time, pipeline code untouched) and
one cProfile of the ``marked+noise`` scan at the largest size is printed.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import hashlib
import io
import json
import pstats
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # `bench.common` from a checkout

from bench.common import command_line, git_revision, machine, now  # noqa: E402
from meshmark.core import scheme  # noqa: E402
from meshmark.core.hashing import owner_codeword  # noqa: E402
from meshmark.core.keys import AssetKey as CoreAssetKey  # noqa: E402
from meshmark.core.shapes import blob  # noqa: E402
from meshmark.core.signature import shape_signature  # noqa: E402
from meshmark.db.models import Asset, IssuedCopy, utcnow  # noqa: E402
from meshmark.db.repository import Repository, new_asset_id  # noqa: E402
from meshmark.pipeline import scan as scan_mod  # noqa: E402
from meshmark.pipeline.config import Settings, load_settings  # noqa: E402
from meshmark.pipeline.files import write_ply_mesh  # noqa: E402
from meshmark.pipeline.ingest import ingest_file, load_asset_key  # noqa: E402
from meshmark.pipeline.registry import open_repository  # noqa: E402
from meshmark.plugins.formats import read_mesh  # noqa: E402

REAL_OWNERS = [f"owner-{i:02d}" for i in range(10)]
OWNER_POOL = REAL_OWNERS + [f"customer-{i:02d}" for i in range(40)]
OWNERS_PER_ASSET = 10
API_FILLERS = 99  # fillers inserted through the Repository API; the rest in ORM batches
BATCH = 1000
NOISE_LEVEL = 1e-3  # of the mean vertex-centroid distance
MARKED_OWNER = "owner-03"
NOISY_OWNER = "owner-07"
TARGET_RATIO = 2.0


# --------------------------------------------------------------------------- the registry


def payload_hex(codeword: np.ndarray) -> str:
    """As ``ingest`` records it."""
    return np.packbits(codeword.astype(np.uint8), bitorder="little").tobytes().hex()


class Filler:
    """Makes filler assets one by one: signature, key blob, 10 issued copies."""

    def __init__(self, template: CoreAssetKey, seed: int = 12345) -> None:
        self.template = template
        self.rng = np.random.default_rng(seed)
        self.count = 0
        self.signature_s = 0.0

    def next(self) -> dict:
        i = self.count
        self.count += 1
        shape_seed = 1000 + i  # never 7, the real asset's seed
        t0 = time.perf_counter()
        mesh = blob(3, seed=shape_seed)
        signature = shape_signature(mesh)
        self.signature_s += time.perf_counter() - t0
        key = CoreAssetKey(
            CoreAssetKey.new_secret(), self.template.profile, self.template.n_bits,
            self.template.params,
        )
        owners = [str(o) for o in self.rng.choice(OWNER_POOL, OWNERS_PER_ASSET, replace=False)]
        return {
            "asset_id": new_asset_id(),
            "source_sha256": hashlib.sha256(f"filler-{i}".encode()).hexdigest(),
            "name": f"filler-{i:05d}.ply",
            "n_vertices": mesh.n_vertices,
            "n_faces": mesh.n_faces,
            "signature": signature,
            "key": key,
            "issues": [
                (owner, payload_hex(owner_codeword(key.secret, owner, key.n_bits)),
                 hashlib.sha256(f"filler-{i}/{owner}".encode()).hexdigest())
                for owner in owners
            ],
        }


def add_through_api(repo: Repository, f: dict) -> None:
    repo.add_asset(
        source_sha256=f["source_sha256"], name=f["name"], n_vertices=f["n_vertices"],
        n_faces=f["n_faces"], signature=f["signature"], profile=f["key"].profile,
        n_bits=f["key"].n_bits, key_blob=f["key"].to_bytes(), asset_id=f["asset_id"],
    )
    for owner, payload, out_hash in f["issues"]:
        repo.record_issue(
            asset_id=f["asset_id"], owner_id=owner, payload_hex=payload, output_sha256=out_hash,
            output_path=f"/delivered/{owner}/{f['name']}", params={"synthetic": True},
        )


def add_batch(repo: Repository, fillers: list[dict]) -> None:
    """One transaction: assets, then their sealed keys and issued copies (ORM, db.models)."""
    with repo.registry.write() as session:
        now_ = utcnow()
        session.add_all(
            Asset(
                id=f["asset_id"], source_sha256=f["source_sha256"], name=f["name"],
                n_vertices=int(f["n_vertices"]), n_faces=int(f["n_faces"]),
                signature=np.asarray(f["signature"], np.float32).tobytes(),
                profile=f["key"].profile, n_bits=int(f["key"].n_bits), created_at=now_,
            )
            for f in fillers
        )
        session.flush()
        # the repository's own sealing (AES-GCM under the master key, asset id as AAD)
        session.add_all(repo._seal(f["asset_id"], f["key"].to_bytes()) for f in fillers)
        session.add_all(
            IssuedCopy(
                asset_id=f["asset_id"], owner_id=owner, payload_hex=payload,
                output_sha256=out_hash, output_path=f"/delivered/{owner}/{f['name']}",
                params={"synthetic": True}, issued_at=now_,
            )
            for f in fillers
            for owner, payload, out_hash in f["issues"]
        )
    repo.registry.invalidate_signatures()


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
    issued = ingest_file(source, REAL_OWNERS, root / "out", settings=settings, repo=repo)
    print(f"  ingest_file: {mesh.n_vertices} vertices, {len(issued)} owners, "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    asset_id = issued[0].asset_id
    by_owner = {r.owner_id: r.output for r in issued}

    noisy = root / "suspects" / "noisy.ply"
    doc = read_mesh(by_owner[NOISY_OWNER])
    V = np.asarray(doc.positions, np.float64)
    amplitude = NOISE_LEVEL * np.mean(np.linalg.norm(V - V.mean(axis=0), axis=1))
    V = V + np.random.default_rng(3).uniform(-amplitude, amplitude, V.shape)
    write_ply_mesh(noisy, V, doc.faces)
    files = {
        "marked": (by_owner[MARKED_OWNER], MARKED_OWNER),
        "marked+noise": (noisy, NOISY_OWNER),
        "unmarked": (source, None),
    }
    return files, asset_id, load_asset_key(repo, asset_id)


# --------------------------------------------------------------------------- timing


class PhaseTimers:
    """Timers around the phases of ``scan_file``, patched into the modules it calls."""

    # (module, attribute, phase)
    TARGETS = [
        (scan_mod, "sha256_file", "hash file"),
        (scan_mod, "_read_analysis_mesh", "read + weld"),
        (scan_mod, "_shortlist", "shortlist"),
        (scheme, "analyze", "analysis"),
        (scan_mod, "load_asset_key", "key load (decrypt)"),
        (scan_mod, "owner_codeword", "codewords"),
        (scheme, "detect", "key tests (detect)"),
        (scan_mod, "_audit", "audit write"),
    ]
    NESTED = [(scan_mod, "shape_signature", "  of which signature")]
    REPO_METHODS = [("issues_for_asset", "plan (issues)"), ("get_asset", "plan (assets)")]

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
        return f"no match (best {best.asset_id if best else None}/{best.owner_id if best else None})"
    if (best.asset_id, best.owner_id) != (asset_id, owner):
        return f"named {best.asset_id}/{best.owner_id}, expected {asset_id}/{owner}"
    return None


def time_scans(path: Path, settings: Settings, repo: Repository, runs: int, expect) -> dict:
    errors = []
    result = scan_mod.scan_file(path, settings=settings, repo=repo)  # warm-up
    if (e := check(result, *expect)) is not None:
        errors.append("warm-up: " + e)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        result = scan_mod.scan_file(path, settings=settings, repo=repo)
        times.append(time.perf_counter() - t0)
        if (e := check(result, *expect)) is not None:
            errors.append(e)
    best = result.best
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "times_s": times,
        "assets_tested": result.assets_tested,
        "pairs_tested": result.pairs_tested,
        "verdict": result.verdict,
        "best": f"{best.owner_id}" if best else None,
        "best_log10_p": best.score.log10_false_alarm if best else None,
        "real_asset_rank": None,
        "errors": errors,
    }


def phase_breakdown(path, settings, repo, runs: int) -> dict[str, float]:
    """Median seconds per phase over ``runs`` instrumented scans (after a warm-up)."""
    timers = PhaseTimers(repo)
    per_run: list[dict[str, float]] = []
    with timers.installed():
        scan_mod.scan_file(path, settings=settings, repo=repo)
        timers.take()
        for _ in range(runs):
            t0 = time.perf_counter()
            scan_mod.scan_file(path, settings=settings, repo=repo)
            total = time.perf_counter() - t0
            phases = timers.take()
            phases["total"] = total
            per_run.append(phases)
    keys = {k for run in per_run for k in run}
    return {k: statistics.median(run.get(k, 0.0) for run in per_run) for k in keys}


def shortlist_rank(repo: Repository, path: Path, asset_id: str, k: int) -> int | None:
    """Where the real asset lands in the signature shortlist (1 = nearest), None if absent."""
    mesh = scan_mod._read_analysis_mesh(path)
    ids = repo.shortlist(shape_signature(mesh), k)
    return ids.index(asset_id) + 1 if asset_id in ids else None


def profile_scan(path, settings, repo) -> str:
    profiler = cProfile.Profile()
    profiler.enable()
    scan_mod.scan_file(path, settings=settings, repo=repo)
    profiler.disable()
    out = io.StringIO()
    pstats.Stats(profiler, stream=out).sort_stats("cumulative").print_stats(25)
    return out.getvalue()


# --------------------------------------------------------------------------- report

PHASE_ORDER = [
    "hash file", "read + weld", "shortlist", "  of which signature", "plan (issues)",
    "plan (assets)", "key load (decrypt)", "analysis", "codewords", "key tests (detect)",
    "audit write",
]


def fmt_ms(s: float) -> str:
    return f"{1000 * s:.0f}" if s >= 0.1 else f"{1000 * s:.1f}"


def render(meta: dict, rows: dict, phases: dict, build: dict) -> str:
    sizes = sorted(rows, key=int)
    files = list(next(iter(rows.values())))
    lines = [
        "# bench/scan: scan time against the registry size",
        "",
        f"Command: `{meta['command']}`  ",
        f"Date: {meta['date']}, revision {meta['revision']}  ",
        f"Machine: {meta['machine']}  ",
        f"Total runtime: {meta['runtime_s']:.0f} s",
        "",
        f"Model: `blob(5)`, {meta['n_vertices']} vertices / {meta['n_faces']} faces, PLY, marked "
        f"with `ingest_file` for 10 owners (robust profile, {meta['n_bits']} bits, "
        f"{meta['snr']} dB); SQLite registry in a temporary home; `shortlist_k` = "
        f"{meta['shortlist_k']}; 10 issued copies per asset. Time = median of {meta['runs']} "
        "`scan_file` calls after one warm-up (wall clock, includes the audit-log write). "
        "Filler assets as described in the docstring of `bench/scan/run.py`: signatures of "
        "generated `blob(3, seed)` shapes, the real key's params with a fresh secret per asset, "
        "sealed per asset; first 99 through the Repository API, the rest in ORM batches.",
        "",
        "| assets | file | median ms | min-max ms | assets tested | pairs tested | verdict "
        "(best owner, log10 p) | real asset's shortlist rank | correct |",
        "|---:|---|---:|---:|---:|---:|---|---:|---|",
    ]
    for size in sizes:
        for name in files:
            r = rows[size][name]
            best = f"{r['verdict']} ({r['best']}, {r['best_log10_p']:.1f})" if r["best"] else r[
                "verdict"]
            lines.append(
                f"| {int(size):,} | {name} | {fmt_ms(r['median_s'])} | "
                f"{fmt_ms(r['min_s'])}-{fmt_ms(r['max_s'])} | {r['assets_tested']} | "
                f"{r['pairs_tested']} | {best} | {r['real_asset_rank']} | "
                f"{'yes' if not r['errors'] else 'NO: ' + '; '.join(r['errors'])} |"
            )
    lines += ["", "## Ratio t(largest) / t(1)", ""]
    lo, hi = sizes[0], sizes[-1]
    lines.append(f"| file | t({int(lo):,}) ms | t({int(hi):,}) ms | ratio | target <= "
                 f"{TARGET_RATIO:g}x |")
    lines.append("|---|---:|---:|---:|---|")
    for name in files:
        a, b = rows[lo][name]["median_s"], rows[hi][name]["median_s"]
        lines.append(f"| {name} | {fmt_ms(a)} | {fmt_ms(b)} | {b / a:.2f} | "
                     f"{'met' if b / a <= TARGET_RATIO else 'NOT met'} |")
    lines += [
        "",
        "## Where the time goes (ms, median of instrumented runs)",
        "",
        "Timers wrapped around the functions `scan_file` calls (patched at run time; the "
        "pipeline code is unchanged). `shortlist` includes the shape signature, the signature "
        "query (cache-stamp query + L2 over the matrix) and the issued-copy hash lookup. "
        "`plan` = `issues_for_asset` and `get_asset` per shortlisted asset.",
        "",
    ]
    cols = [(s, f) for s in sizes for f in files if (s, f) in phases]
    lines.append("| phase | " + " | ".join(f"{int(s):,} / {f}" for s, f in cols) + " |")
    lines.append("|---|" + "---:|" * len(cols))
    for phase in PHASE_ORDER + ["other", "total"]:
        vals = []
        for c in cols:
            p = phases[c]
            if phase == "other":
                v = p["total"] - sum(p.get(k, 0.0) for k in PHASE_ORDER if not k.startswith(" "))
            else:
                v = p.get(phase, 0.0)
            vals.append(fmt_ms(v))
        lines.append(f"| {phase} | " + " | ".join(vals) + " |")
    lines += ["", "## Building the registries", "", "| assets | seconds to grow to this size |",
              "|---:|---:|"]
    for size in sizes:
        lines.append(f"| {int(size):,} | {build[size]:.1f} |")
    lines.append("")
    lines.append(f"Filler signatures (`blob(3)` + `shape_signature`) took "
                 f"{meta['signature_s']:.1f} s of that in all.")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1,100,1000,10000")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="write the markdown here")
    ap.add_argument("--json", type=Path, default=None, help="write the raw numbers here")
    args = ap.parse_args(argv)
    sizes = sorted(int(s) for s in args.sizes.split(","))
    assert sizes[0] >= 1
    start = time.perf_counter()
    meta = {"command": command_line(), "date": now(), "machine": machine(),
            "revision": git_revision(), "runs": args.runs}

    rows: dict[int, dict] = {}
    phases: dict[tuple[int, str], dict] = {}
    build: dict[int, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-bench-scan-") as tmp:
        root = Path(tmp)
        settings = load_settings(home=root / "home", environ={})
        repo = open_repository(settings, create=True)
        try:
            for owner in OWNER_POOL:
                repo.add_owner(owner)
            print("real asset:", flush=True)
            files, asset_id, real_key = make_files(root, settings, repo)
            source_doc = read_mesh(files["unmarked"][0])
            meta.update(n_vertices=len(source_doc.positions), n_faces=len(source_doc.faces),
                        n_bits=real_key.n_bits, snr=settings.target_snr_db,
                        shortlist_k=settings.shortlist_k)
            filler = Filler(real_key)
            for size in sizes:
                build[size] = grow(repo, filler, size)
                print(f"{size} assets (grown in {build[size]:.1f} s):", flush=True)
                rows[size] = {}
                for name, (path, owner) in files.items():
                    r = time_scans(path, settings, repo, args.runs, (asset_id, owner))
                    r["real_asset_rank"] = shortlist_rank(repo, path, asset_id,
                                                          settings.shortlist_k)
                    rows[size][name] = r
                    print(f"  {name:13s} {fmt_ms(r['median_s']):>6s} ms  assets "
                          f"{r['assets_tested']:3d} pairs {r['pairs_tested']:4d}  "
                          f"{r['verdict']} {r['best']} rank {r['real_asset_rank']}"
                          + (f"  ERRORS {r['errors']}" if r["errors"] else ""), flush=True)
                    phases[(size, name)] = phase_breakdown(path, settings, repo, 3)
            meta["signature_s"] = filler.signature_s
            print("\ncProfile of one marked+noise scan at the largest size (cumulative):")
            print(profile_scan(files["marked+noise"][0], settings, repo))
        finally:
            repo.registry.close()
    meta["runtime_s"] = time.perf_counter() - start
    text = render(meta, rows, phases, build)
    print(text)
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    if args.json:
        args.json.write_text(json.dumps(
            {"meta": meta, "rows": {str(k): v for k, v in rows.items()},
             "phases": {f"{s}/{f}": p for (s, f), p in phases.items()},
             "build_s": {str(k): v for k, v in build.items()}}, indent=1))
    failed = [(s, f) for s in rows for f in rows[s] if rows[s][f]["errors"]]
    if failed:
        print(f"WRONG RESULTS at {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
