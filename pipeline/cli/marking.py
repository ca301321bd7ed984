"""``meshmark embed``, ``scan`` and ``verify``: marking copies and naming the owner of a leak."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from meshmark.core.errors import MeshmarkError
from meshmark.pipeline.cli import startup
from meshmark.pipeline.cli.common import (
    JSON_OPTION,
    CliState,
    one_line,
    print_json,
    probability,
    record,
    refuse_meshmark_state,
    state,
    table,
)

if TYPE_CHECKING:
    from meshmark.pipeline.config import Settings
    from meshmark.pipeline.scan import ScanResult

EXIT_MATCH, EXIT_NO_MATCH, EXIT_ERROR = 0, 1, 2


def embed(
    ctx: typer.Context,
    input_path: Annotated[
        Path, typer.Argument(metavar="INPUT", help="Source model (OBJ, PLY, glTF/GLB).")
    ],
    owners: Annotated[
        list[str], typer.Option("--owner", help="Owner id; repeat for several owners.")
    ],
    out: Annotated[
        str,
        typer.Option(
            metavar="PATH",
            help="Output FILE for one owner; a FOLDER (several owners, or for one an existing "
            "folder or one written with a trailing '/') receives <owner-id>/<input name>.",
        ),
    ],
    asset: Annotated[
        str | None, typer.Option("--asset", help="Reuse this registered asset (and its key).")
    ] = None,
    bits: Annotated[
        int | None,
        typer.Option(help="Payload bits of a new asset, 8-4096 (default from settings: 64)."),
    ] = None,
    snr: Annotated[
        float | None,
        typer.Option(help="Target SNR of each copy, 20-100 dB (default from settings: 60)."),
    ] = None,
    clean_output: Annotated[
        bool,
        typer.Option(
            "--clean-output",
            help="Deliver the welded, cleaned mesh (PLY/OBJ, positions and triangles only) "
            "instead of the input with moved positions.",
        ),
    ] = False,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Write one marked copy of INPUT per owner and record each issue.

    Registers the asset if the file is new (the same file reuses its asset and key).
    """
    with startup.imports():
        from meshmark.pipeline.embed import embed_file
        from meshmark.pipeline.shortlist import refresh

    cli = state(ctx)
    settings = cli.settings()
    with cli.repository(settings) as repo:
        results = embed_file(
            input_path,
            owners,
            out,
            asset_id=asset,
            n_bits=bits,
            target_snr_db=snr,
            clean_output=clean_output,
            settings=settings,
            repo=repo,
        )
        if any(r.new_asset for r in results):  # its descriptors join the stored shortlist index
            refresh(repo)  # now, once per command, so the next scan only reads it
    if as_json:
        documents = [r.to_dict() for r in results]
        print_json(documents[0] if len(documents) == 1 else documents)
        return
    first = results[0]
    table(
        f"asset {first.asset_id} ({'new' if first.new_asset else 'registered'}): "
        f"{len(results)} cop(ies)",
        ("owner", "output", "bits", "SNR dB"),
        [(r.owner_id, r.output, r.bits, f"{r.snr_db:.1f}") for r in results],
    )


def _scan_table(result: ScanResult) -> None:
    best = result.best
    named = ", ".join(c.owner_id for c in result.named if best and c.asset_id == best.asset_id)
    headline = (
        f"{result.file}: [bold green]match[/] — asset {best.asset_id}, owners {named} "
        "(an average of their copies)"
        if result.collusion and best is not None
        else f"{result.file}: [bold green]match[/] — asset {best.asset_id}, owner {best.owner_id}"
        if result.verdict == "match" and best is not None
        else f"{result.file}: [bold]no match[/] ({result.pairs_tested} candidate(s) tested)"
    )
    table(
        headline,
        ("asset", "owner", "reading", "bits agree", "erasures", "accuracy", "false alarm p",
         "verdict"),  # fmt: skip
        [
            (
                c.asset_id,
                c.owner_id,
                # a pair read both blind and registered to its original is two rows: say which
                "registered" if c.alignment is not None else "blind",
                f"{c.score.bits_agree}/{c.score.bits_total}",
                c.score.erasures,
                f"{c.score.bit_accuracy:.3f}",
                probability(c.score.false_alarm_probability),
                c.verdict,
            )
            for c in result.candidates
        ],
    )


REPORT_OPTION = typer.Option(
    "--report", metavar="PATH.html",
    help="Also write a self-contained, signed evidence report (HTML) here.",
)


def check_report_target(report: Path, suspect: Path) -> None:
    """Refuse, before the scan, a ``--report`` path that would replace the suspect itself (the
    evidence) or any model or side file: a report is HTML, and the atomic write replaces
    whatever is at its path."""
    from meshmark.pipeline.inbox import is_side_file
    from meshmark.plugins.formats import available_formats

    with contextlib.suppress(OSError):
        if report.exists() and suspect.exists() and report.samefile(suspect):
            raise MeshmarkError("the report would overwrite the suspect file", str(report))
    model_suffixes = {s.lower() for f in available_formats().values() for s in f.suffixes}
    if report.suffix.lower() in model_suffixes or is_side_file(report):
        raise MeshmarkError(
            f"the report is HTML: a {report.suffix} path would overwrite a model or its side "
            "file (name it PATH.html)", str(report),
        )


WORKERS_OPTION = typer.Option(
    "--workers", min=1,
    help="Processes scanning several FILEs at once (default: this machine's CPUs; 1 scans "
    "them one after another in this process).",
)


def scan(
    ctx: typer.Context,
    files: Annotated[list[Path], typer.Argument(metavar="FILE...", help="Suspect models.")],
    report: Annotated[Path | None, REPORT_OPTION] = None,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Search the whole registry blindly for each file's asset and owner.

    Exit 0 if every file matched, 1 if any did not, 2 if any could not be scanned (each error
    is one line on stderr; with --json, files in error are left out of the list). Results come
    in the order of the FILEs whatever --workers is; on a terminal a progress bar shows on
    stderr. --report takes one FILE; a report that cannot be written is an error (exit 2)
    after the scan, which stays in the audit log.
    """
    with startup.imports():
        from meshmark.pipeline.scan import scan_file_in_context

    cli = state(ctx)
    settings = cli.settings()
    if report is not None and len(files) != 1:
        raise MeshmarkError("--report writes the report of one FILE: scan one file at a time",
                            str(report))  # fmt: skip
    if report is not None:
        check_report_target(report, files[0])
        refuse_meshmark_state(report, settings)
    if len(files) == 1:
        with cli.repository(settings) as repo:
            result, context = scan_file_in_context(files[0], settings=settings, repo=repo)
            if report is not None:
                from meshmark.pipeline.report import write_report

                written = write_report(result, context, report, mode="scan", settings=settings,
                                       repo=repo)  # fmt: skip
                if as_json:
                    print_json({**result.to_dict(), "report": written.to_dict()})
                else:
                    _scan_table(result)
                    typer.echo(f"report: {written.path} (sha256 {written.sha256})")
                raise typer.Exit(EXIT_MATCH if result.verdict == "match" else EXIT_NO_MATCH)
        results = [result]
        errors = 0
    else:
        results, errors = _crawl(cli, settings, files, workers, as_json)
    if as_json:
        documents = [r.to_dict() for r in results]
        print_json(documents[0] if len(files) == 1 else documents)
    else:
        for result in results:
            _scan_table(result)
    if errors:
        raise typer.Exit(EXIT_ERROR)
    raise typer.Exit(EXIT_MATCH if all(r.verdict == "match" for r in results) else EXIT_NO_MATCH)


def _crawl(
    cli: CliState, settings: Settings, files: list[Path], workers: int | None, as_json: bool
) -> tuple[list[ScanResult], int]:
    """Scan several files (in worker processes unless ``workers`` is 1): the results in input
    order, and how many files failed (each failure's line printed on stderr, in order)."""
    from meshmark.pipeline import crawl
    from meshmark.pipeline.cli import progress

    n_workers = min(workers or crawl.default_workers(), len(files))
    if n_workers > 1:
        crawl.open_crawl_repository(settings).close()  # no registry: one error, no workers
    results: list[ScanResult] = []
    errors = 0
    with contextlib.ExitStack() as stack:
        advance, say = stack.enter_context(
            progress.scan_progress(len(files), progress.wanted(len(files), as_json))
        )
        if n_workers == 1:
            repo = stack.enter_context(contextlib.closing(crawl.open_crawl_repository(settings)))
            outcomes = crawl.scan_in_process(files, settings=settings, repo=repo,
                                             on_done=lambda _o: advance())  # fmt: skip
        else:
            pool = stack.enter_context(crawl.ScanPool(settings, n_workers, debug=cli.debug))
            outcomes = pool.scan(files, on_done=lambda _o: advance())
        for outcome in outcomes:
            if outcome.result is not None:
                results.append(outcome.result)
            else:
                errors += 1
                say(one_line(f"meshmark: {outcome.error}"))
    return results, errors


def verify(
    ctx: typer.Context,
    file: Annotated[Path, typer.Argument(metavar="FILE")],
    asset: Annotated[str, typer.Option("--asset", help="Asset id.")],
    owner: Annotated[str, typer.Option("--owner", help="Owner id.")],
    report: Annotated[Path | None, REPORT_OPTION] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Test one asset/owner pair, whatever the verdict. Exit 0 match, 1 no match, 2 error."""
    with startup.imports():
        from meshmark.pipeline.scan import verify_file_in_context

    cli = state(ctx)
    settings = cli.settings()
    if report is not None:
        check_report_target(report, file)
        refuse_meshmark_state(report, settings)
    written = None
    with cli.repository(settings) as repo:
        candidate, result, context = verify_file_in_context(
            file, asset, owner, settings=settings, repo=repo
        )
        if report is not None:
            from meshmark.pipeline.report import write_report

            written = write_report(result, context, report, mode="verify", settings=settings,
                                   repo=repo)  # fmt: skip
    document = candidate.to_dict()
    if written is not None:
        document["report"] = written.to_dict()
    if as_json:
        print_json(document)
    else:
        record(f"{file}: {candidate.verdict}", document)
    sys.stdout.flush()
    raise typer.Exit(EXIT_MATCH if candidate.verdict == "match" else EXIT_NO_MATCH)


def register(app: typer.Typer) -> None:
    """Add these commands to the root app."""
    app.command("embed")(embed)
    app.command("scan")(scan)
    app.command("verify")(verify)
