"""``meshmark embed``, ``scan`` and ``verify``: marking copies and naming the owner of a leak."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from meshmark.core.errors import MeshmarkError
from meshmark.pipeline.cli.common import JSON_OPTION, print_json, probability, record, state, table

if TYPE_CHECKING:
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
        Path,
        typer.Option(
            help="Output FILE for one owner (an existing folder gets <input name> inside); "
            "for several owners a FOLDER receiving <owner-id>/<input name>."
        ),
    ],
    asset: Annotated[
        str | None, typer.Option("--asset", help="Reuse this registered asset (and its key).")
    ] = None,
    bits: Annotated[
        int | None, typer.Option(help="Payload bits of a new asset (default from settings: 64).")
    ] = None,
    snr: Annotated[
        float | None, typer.Option(help="Target SNR in dB of each copy (default 60).")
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
    from meshmark.pipeline.embed import embed_file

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
    headline = (
        f"{result.file}: [bold green]match[/] — asset {best.asset_id}, owner {best.owner_id}"
        if result.verdict == "match" and best is not None
        else f"{result.file}: [bold]no match[/] ({result.pairs_tested} candidate(s) tested)"
    )
    table(
        headline,
        ("asset", "owner", "bits agree", "erasures", "accuracy", "false alarm p", "verdict"),
        [
            (
                c.asset_id,
                c.owner_id,
                f"{c.score.bits_agree}/{c.score.bits_total}",
                c.score.erasures,
                f"{c.score.bit_accuracy:.3f}",
                probability(c.score.false_alarm_probability),
                c.verdict,
            )
            for c in result.candidates
        ],
    )


def scan(
    ctx: typer.Context,
    files: Annotated[list[Path], typer.Argument(metavar="FILE...", help="Suspect models.")],
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Search the whole registry blindly for each file's asset and owner.

    Exit 0 if every file matched, 1 if any did not, 2 if any could not be scanned (each error
    is one line on stderr; with --json, files in error are left out of the list).
    """
    from meshmark.pipeline.scan import scan_file

    cli = state(ctx)
    settings = cli.settings()
    results: list[ScanResult] = []
    errors = 0
    with cli.repository(settings) as repo:
        for path in files:
            try:
                results.append(scan_file(path, settings=settings, repo=repo))
            except MeshmarkError as err:
                if len(files) == 1:
                    raise
                errors += 1
                typer.echo(f"meshmark: {err}", err=True)
    if as_json:
        documents = [r.to_dict() for r in results]
        print_json(documents[0] if len(files) == 1 else documents)
    else:
        for result in results:
            _scan_table(result)
    if errors:
        raise typer.Exit(EXIT_ERROR)
    raise typer.Exit(EXIT_MATCH if all(r.verdict == "match" for r in results) else EXIT_NO_MATCH)


def verify(
    ctx: typer.Context,
    file: Annotated[Path, typer.Argument(metavar="FILE")],
    asset: Annotated[str, typer.Option("--asset", help="Asset id.")],
    owner: Annotated[str, typer.Option("--owner", help="Owner id.")],
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Test one asset/owner pair, whatever the verdict. Exit 0 match, 1 no match, 2 error."""
    from meshmark.pipeline.scan import verify_file

    cli = state(ctx)
    settings = cli.settings()
    with cli.repository(settings) as repo:
        candidate = verify_file(file, asset, owner, settings=settings, repo=repo)
    if as_json:
        print_json(candidate.to_dict())
    else:
        record(f"{file}: {candidate.verdict}", candidate.to_dict())
    sys.stdout.flush()
    raise typer.Exit(EXIT_MATCH if candidate.verdict == "match" else EXIT_NO_MATCH)


def register(app: typer.Typer) -> None:
    """Add these commands to the root app."""
    app.command("embed")(embed)
    app.command("scan")(scan)
    app.command("verify")(verify)
