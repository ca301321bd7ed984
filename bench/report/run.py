"""Time of the evidence report's pictures on a 500k-vertex suspect (target: under 5 s).

The mesh is bench/speed's 500k-vertex surface (bunny.ply from ../shared/models, reduced by
MeshLab's quadric edge collapse, then Loop-subdivided). Measured in this process, after one
untimed call that compiles the renderer's numba loops (cached on disk; the cold call is reported
apart):

1. the two renders a report makes of the suspect: the plain one (420 x 360, beside the issued
   copy) and the one coloured by agreement (560 x 420), each with its PNG encoding;
2. with ``--full``: the whole report of a real scan: the mesh registered and issued to one owner,
   its copy scanned, then ``write_report`` timed (the candidate read again cell by cell, all
   renders of suspect and issued copy, the plots, HTML, signature, audit record).

    python bench/report/run.py            # renders only, prints a table
    python bench/report/run.py --full --out bench/report/RESULTS.md
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "speed"))

import common  # noqa: E402
import numpy as np  # noqa: E402

TARGET_SECONDS = 5.0
NOTE = (
    "`write_report` (with `--full`) is everything after the scan: the candidate read again "
    "cell by cell under its key (as the scan read it), the issued copy loaded and hashed, "
    "three renders, two charts, the page, its signature and the audit record. All timings "
    "are on a 2-core machine shared with other jobs (load average below): expect them "
    "several times shorter on an idle one."
)


def best_of(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--full", action="store_true", help="also time a whole report")
    parser.add_argument("--out", type=Path, help="write the results as Markdown here")
    args = parser.parse_args()

    from run import make_mesh  # bench/speed/run.py

    from meshmark.pipeline.report import plots
    from meshmark.pipeline.report.render import View, png_bytes, render

    V, F, recipe = make_mesh(500_000)
    rng = np.random.default_rng(0)
    colours = plots.agreement_colours(rng.uniform(-1, 1, len(F)), rng.uniform(0, 1, len(F)))
    view = View.fitting(V)

    t = time.perf_counter()
    png_bytes(render(V, F, view, size=(420, 360)))
    cold = time.perf_counter() - t
    plain, _ = best_of(lambda: png_bytes(render(V, F, view, size=(420, 360))), args.repeats)
    coloured, _ = best_of(
        lambda: png_bytes(render(V, F, view, size=(560, 420), face_colours=colours)), args.repeats
    )
    rows = [
        ("first render in this process (numba cache warm or cold)", cold),
        ("plain render 420 x 360 + PNG", plain),
        ("coloured render 560 x 420 + PNG", coloured),
        ("both renders of the suspect", plain + coloured),
    ]
    if args.full:
        rows += full_report(V, F)
    lines = [
        "# Evidence report: rendering time on a 500k-vertex suspect",
        "",
        f"Mesh: {len(V):,} vertices, {len(F):,} faces (bunny.ply, {recipe}).",
        f"Best of {args.repeats} unless said. Target: the suspect renders in under "
        f"{TARGET_SECONDS:.0f} s.",
        "",
        "| step | seconds |",
        "|---|---|",
        *(f"| {name} | {seconds:.2f} |" for name, seconds in rows),
        "",
        f"Target {'met' if plain + coloured < TARGET_SECONDS else 'NOT met'}: both renders of "
        f"the suspect take {plain + coloured:.2f} s.",
        "",
        NOTE,
        "",
        f"Command: `{common.command_line()}`",
        "",
        f"Machine: {common.machine()}",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text)


def full_report(V: np.ndarray, F: np.ndarray) -> list[tuple[str, float]]:
    """(step, seconds) of a real scan and its report on the 500k mesh (one run each)."""
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository
    from meshmark.pipeline.embed import embed_file
    from meshmark.pipeline.report import write_report
    from meshmark.pipeline.scan import scan_file_in_context
    from meshmark.plugins.formats import write_ply_mesh

    with tempfile.TemporaryDirectory(prefix="meshmark-bench-report-") as tmp:
        root = Path(tmp)
        settings = load_settings(home=root / "home", environ={})
        repo = open_repository(settings, create=True)
        try:
            repo.add_owner("acme", name="ACME Games")
            source = root / "bunny-500k.ply"
            write_ply_mesh(source, V, F)
            t = time.perf_counter()
            issued = embed_file(source, ["acme"], root / "acme.ply", settings=settings, repo=repo)
            t_embed = time.perf_counter() - t
            t = time.perf_counter()
            result, context = scan_file_in_context(issued[0].output, settings=settings, repo=repo)
            t_scan = time.perf_counter() - t
            assert result.verdict == "match", result.to_dict()
            t = time.perf_counter()
            written = write_report(result, context, root / "report.html", mode="scan",
                                   settings=settings, repo=repo)  # fmt: skip
            t_report = time.perf_counter() - t
            size = written.path.stat().st_size
        finally:
            repo.close()
    return [
        ("(full) embed the 500k asset for one owner", t_embed),
        ("(full) scan its copy", t_scan),
        (f"(full) write_report: whole report, {size / 1e6:.2f} MB", t_report),
    ]


if __name__ == "__main__":
    main()
