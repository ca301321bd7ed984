"""What a fresh process pays to load the partial-match shortlist's persisted index, and what
bringing it up to date at ingest (``shortlist.refresh``) costs, this tree against another
revision in the same run.

    python bench/scan/index_load.py [--assets 10000] [--compare REV] [--runs 3] [--out FILE]

Registry: SQLite in ``--registry`` (built once and reused), ``--assets`` assets, each with a
reference row whose descriptor set is the index share (``index_blob``, a distinct seeded choice
of 64) of the reference of one of ``POOL`` generated shapes ``blob(4, seed)``: real FPFH
descriptors, as many as a registry of that size holds. The reference blob itself is a
placeholder (the load reads only the index row and the (asset, stored at) listing). Each tree
gets its own copy of the registry with the index that tree stores (built, or upgraded from the
other tree's, by one warm-up process), then fresh processes alternate between the trees. Each
process times, wall and CPU: the index row read and decrypted (``load_descriptor_index``), the
blob parsed (``DescriptorIndex.from_bytes``), the update (the references' stamp compared with
the one it was stored with, when it has one, and else the diff against their listing), the
first vote of a 150-descriptor suspect (the compiled search's first call included), and in all.
A last process per tree adds one asset and times ``shortlist.refresh`` (the index loaded, the
new row opened, stored again sealed): what calling it at ingest adds.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import command_line, git_revision, machine, now, revision_tree, worker_run  # noqa: E402

POOL = 32
ENV = "MESHMARK_BENCH_INDEX_LOAD"


def build(registry: Path, n_assets: int) -> float:
    """The registry of the module docstring; seconds it took."""
    import numpy as np

    from meshmark.core.registration import Reference
    from meshmark.db.database import open_database
    from meshmark.db.models import Asset, utcnow
    from meshmark.db.repository import Repository
    from meshmark.pipeline import registered
    from meshmark.pipeline import shortlist as S
    from meshmark.testing.shapes import blob

    t0 = time.perf_counter()
    pool = [Reference.from_bytes(registered.reference_blobs(blob(4, seed=50_000 + j))[0])
            .descriptors for j in range(POOL)]  # fmt: skip
    registry.mkdir(parents=True, exist_ok=True)
    database = open_database(f"sqlite:///{registry / 'r.db'}", registry / "home", create=True)
    repo = Repository(database)
    for start in range(0, n_assets, 1000):
        with database.write() as session:
            ids = [f"a-{i:012x}" for i in range(start, min(n_assets, start + 1000))]
            session.add_all(
                Asset(id=a, source_sha256=f"{i + start:064x}", name=f"filler-{i + start}",
                      n_vertices=2562, n_faces=5120, signature=np.zeros(16, np.float32).tobytes(),
                      profile="robust", n_bits=64, created_at=utcnow())
                for i, a in enumerate(ids)
            )  # fmt: skip
            session.flush()
            session.add_all(
                repo._seal_reference(a, b"placeholder",
                                     S.index_blob(pool[(i + start) % POOL], seed=i + start))
                for i, a in enumerate(ids)
            )  # fmt: skip
    database.close()
    return time.perf_counter() - t0


def _timed(fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def worker() -> None:
    """One fresh process: the phases of the module docstring, as JSON on the last line."""
    import numpy as np

    job = json.loads(os.environ[ENV])
    t_import = time.perf_counter()
    from meshmark.db.database import open_database
    from meshmark.db.repository import Repository
    from meshmark.pipeline import shortlist as S

    registry = Path(job["registry"])
    database = open_database(f"sqlite:///{registry / 'r.db'}", registry / "home")
    repo = Repository(database)
    out: dict = {"import_s": time.perf_counter() - t_import, "load1": os.getloadavg()[0]}
    q = np.random.default_rng(7).random((150, 33)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if job["mode"] == "warm":
        S.descriptor_index(repo).votes(q)  # build or upgrade, store; compile the search
    elif job["mode"] == "load":
        t, c = time.perf_counter(), time.process_time()
        blob, out["read_wall"], out["read_cpu"] = _timed(repo.load_descriptor_index)
        index, out["parse_wall"], out["parse_cpu"] = _timed(
            lambda: S.DescriptorIndex.from_bytes(blob))  # fmt: skip
        changed, out["update_wall"], out["update_cpu"] = _timed(  # as descriptor_index does
            lambda: index.stamp != repo.reference_stamp() and S.update(repo, index))
        _, out["vote_wall"], out["vote_cpu"] = _timed(lambda: index.votes(q))
        out["total_wall"], out["total_cpu"] = time.perf_counter() - t, time.process_time() - c
        out["bytes"], out["changed"], out["assets"] = len(blob), bool(changed), len(index.ids)
    else:  # refresh after one more asset
        repo.add_asset(source_sha256="f" * 64, name="newcomer", n_vertices=10, n_faces=20,
                       signature=np.zeros(16, np.float32), profile="robust", n_bits=64,
                       key_blob=b"key", reference=(b"placeholder", S.index_blob(q)))  # fmt: skip
        _, out["refresh_wall"], out["refresh_cpu"] = _timed(lambda: S.refresh(repo))
    out["maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    database.close()
    print(json.dumps(out))


def run(registry: Path, mode: str, tree: str | None) -> dict:
    os.environ[ENV] = json.dumps({"registry": str(registry), "mode": mode})
    return worker_run(__file__, tree)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", type=int, default=10_000)
    ap.add_argument("--registry", type=Path, default=Path(".cache/bench-index-load"))
    ap.add_argument("--compare", default=None, help="a git revision to time beside this tree")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker()
        return 0
    started, load_start = machine(), os.getloadavg()
    base = args.registry / f"{args.assets}"
    build_s = None
    if not (base / "r.db").exists():
        build_s = build(base, args.assets)
    work = Path(tempfile.mkdtemp(prefix="index-load-"))
    trees: dict[str, str | None] = {"this tree": None}
    if args.compare:
        (work / "before").mkdir()
        trees = {args.compare: str(revision_tree(args.compare, work / "before")), **trees}
    copies = {}
    for name, tree in trees.items():  # each tree's own copy, with the index it stores
        copies[name] = work / name.replace(" ", "-")
        shutil.copytree(base, copies[name])
        run(copies[name], "warm", tree)
    rows: dict[str, list[dict]] = {name: [] for name in trees}
    for _ in range(args.runs):
        for name, tree in trees.items():
            rows[name].append(run(copies[name], "load", tree))
            print(name, json.dumps(rows[name][-1]), flush=True)
    refresh = {name: run(copies[name], "refresh", tree) for name, tree in trees.items()}
    shutil.rmtree(work)
    text = render(args, rows, refresh, started, load_start, build_s)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


def render(args, rows, refresh, started, load_start, build_s) -> str:
    import numpy as np

    def med(name: str, key: str) -> float:
        return float(np.median([r[key] for r in rows[name]]))

    def cell(name: str, key: str) -> str:
        return f"{med(name, key + '_wall'):.2f} / {med(name, key + '_cpu'):.2f}"

    end = os.getloadavg()
    lines = [
        "## Loading the persisted index (bench/scan/index_load.py)", "",
        f"Command: `{command_line()}`  ",
        f"{now()}, revision {git_revision()} (+ working tree); {started}; at the end "
        f"{end[0]:.1f} / {end[1]:.1f} / {end[2]:.1f}. {args.assets:,} assets"
        + (f" (registry built in {build_s:.0f} s)" if build_s else "") + ". Median of "
        f"{args.runs} fresh processes per tree, alternated; wall / CPU seconds.", "",
        "| tree | stored bytes | read + decrypt | parse | update (listing) | first vote | "
        "in all | refresh after one ingest | max RSS MB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name in rows:
        r = refresh[name]
        lines.append(
            f"| {name} | {int(med(name, 'bytes')):,} | {cell(name, 'read')} | "
            f"{cell(name, 'parse')} | {cell(name, 'update')} | {cell(name, 'vote')} | "
            f"{cell(name, 'total')} | "
            f"{r['refresh_wall']:.2f} / {r['refresh_cpu']:.2f} | {med(name, 'maxrss_mb'):.0f} |"
        )
    lines += ["", "1-min load at each process's start: "
              + ", ".join(f"{r['load1']:.1f}" for name in rows for r in rows[name]) + ".", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
