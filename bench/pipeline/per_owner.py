"""What each owner of a fan-out still costs: the stages of ``run_jobs``, timed in one process.

    python bench/pipeline/per_owner.py [--models 30] [--owners 3] [--bits 64] [--subdivisions 4]

Every generated model (organic blobs, one seed each: a new asset per model) is marked twice, on
two fresh SQLite registries, alternating which goes first: once for 1 owner, once for
``--owners`` owners, each as the journaled jobs of one input run by
:func:`meshmark.pipeline.worker.run_jobs` (what a batch worker does). The stages are timed by
wrapping the functions that do them; prints per model the milliseconds of each stage on each
side and what the extra owners add, per extra owner, and the ratio of the two sides' totals
(wall and CPU time of this process). In-process: no interpreter start, no process pool (see
``run.py`` for the whole process).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from run import OWNERS, fresh_home  # noqa: E402  (this folder's script)

from meshmark.db.journal import Journal
from meshmark.db.repository import Repository
from meshmark.pipeline import embed as embed_module
from meshmark.pipeline import worker as worker_module
from meshmark.pipeline.inbox import JobPlan
from meshmark.pipeline.worker import enqueue, run_jobs
from meshmark.plugins.formats import write_ply_mesh
from meshmark.testing.shapes import blob

STAGES: dict[str, tuple[Any, str]] = {
    "hash input": (worker_module, "sha256_file"),
    "read": (embed_module, "read_mesh"),
    "weld and clean": (embed_module, "weld_and_clean"),
    "analyse": (embed_module.api, "analyze"),
    "new key (register)": (embed_module, "_register"),
    "codeword": (embed_module, "owner_codeword"),
    "embed pass": (embed_module.api, "embed"),
    "carry back": (embed_module, "apply_displacement"),
    "write + record": (embed_module, "_deliver"),
    "  of which record": (Repository, "record_issue"),
    "journal: claim": (Journal, "claim_many"),
    "journal: read jobs": (Journal, "get_many"),
    "journal: mark done": (Journal, "mark_done_many"),
}


def instrument(spent: dict[str, float]) -> None:
    """Wrap every stage's function so that its time adds up in ``spent``."""
    for stage, (owner, name) in STAGES.items():
        original: Callable[..., Any] = getattr(owner, name)

        def timed(*args: Any, _f: Callable[..., Any] = original, _s: str = stage,
                  **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                spent[_s] += time.perf_counter() - started

        setattr(owner, name, timed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=int, default=30)
    parser.add_argument("--owners", type=int, default=3)
    parser.add_argument("--bits", type=int, default=64)
    parser.add_argument("--subdivisions", type=int, default=4)
    args = parser.parse_args()
    owners = list(OWNERS[: args.owners])
    spent: dict[str, float] = defaultdict(float)
    instrument(spent)
    with tempfile.TemporaryDirectory(prefix="meshmark-owner-") as tmp:
        root = Path(tmp)
        sides = {1: fresh_home(root, "one", owners[:1], args.bits),
                 len(owners): fresh_home(root, "many", owners, args.bits)}
        stages: dict[int, dict[str, list[float]]] = {n: defaultdict(list) for n in sides}
        totals: dict[int, dict[str, list[float]]] = {n: defaultdict(list) for n in sides}
        for i in range(args.models + 1):  # model 0 warms up (imports, numba) and is dropped
            mesh = blob(args.subdivisions, seed=500 + i)
            source = root / "models" / f"m{i:03d}.ply"
            write_ply_mesh(source, mesh.vertices, mesh.faces)
            order = list(sides) if i % 2 == 0 else list(sides)[::-1]
            for n in order:
                settings, repo = sides[n]
                jobs = [enqueue(repo, JobPlan(source, o, root / f"out-{n}" / o / source.name,
                                              Path(source.name))) for o in owners[:n]]
                spent.clear()
                wall, cpu = time.perf_counter(), time.process_time()
                outcomes = run_jobs([j.id for j in jobs], settings=settings, repo=repo,
                                    worker="bench:1")
                wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
                assert all(o.state == "done" for o in outcomes), outcomes
                if i == 0:
                    continue
                for stage in STAGES:
                    stages[n][stage].append(1000 * spent.get(stage, 0.0))
                totals[n]["wall"].append(1000 * wall)
                totals[n]["cpu"].append(1000 * cpu)
        for _settings, repo in sides.values():
            repo.close()
    many = len(owners)
    print(f"{args.models} models, {blob(args.subdivisions).n_vertices} vertices, {args.bits} bits;"
          f" median ms per model\n")
    print(f"| stage | 1 owner | {many} owners | per extra owner |")
    print("|---|---|---|---|")
    for stage in [*STAGES, "wall", "cpu"]:
        one = statistics.median((stages[1] if stage in STAGES else totals[1])[stage])
        more = statistics.median((stages[many] if stage in STAGES else totals[many])[stage])
        label = {"wall": "**total (wall)**", "cpu": "**total (CPU)**"}.get(stage, stage)
        print(f"| {label} | {one:.1f} | {more:.1f} | {(more - one) / (many - 1):+.1f} |")
    wall_ratio = statistics.median(totals[many]["wall"]) / statistics.median(totals[1]["wall"])
    cpu_ratio = statistics.median(totals[many]["cpu"]) / statistics.median(totals[1]["cpu"])
    print(f"\n{many} owners / 1 owner per model: {wall_ratio:.2f}x wall, {cpu_ratio:.2f}x CPU")


if __name__ == "__main__":
    main()
