"""``meshmark assets list/show``: the registered source models."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from meshmark.pipeline.cli.common import JSON_OPTION, print_json, record, state, table

app = typer.Typer(help="Inspect registered assets (source models).", no_args_is_help=True)


@app.command("list")
def list_assets(ctx: typer.Context, as_json: Annotated[bool, JSON_OPTION] = False) -> None:
    """List every asset, oldest first."""
    with state(ctx).repository() as repo:
        assets = repo.list_assets()
    if as_json:
        print_json([a.to_dict() for a in assets])
        return
    table(
        f"{len(assets)} asset(s)",
        ("id", "name", "vertices", "faces", "profile", "bits", "created"),
        [
            (a.id, a.name, a.n_vertices, a.n_faces, a.profile, a.n_bits,
             a.to_dict()["created_at"])
            for a in assets
        ],
    )


@app.command("show")
def show(
    ctx: typer.Context,
    asset_id: Annotated[str, typer.Argument(metavar="ID")],
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Show an asset and the copies issued of it (never its key)."""
    with state(ctx).repository() as repo:
        asset = repo.get_asset(asset_id)
        issues = repo.issues_for_asset(asset_id)
    copies = [
        {"owner_id": i.owner_id, "output": i.output_path, "output_sha256": i.output_sha256,
         "snr_db": (i.params or {}).get("snr_db"), "issued_at": i.to_dict()["issued_at"]}
        for i in issues
    ]
    if as_json:
        print_json({**asset.to_dict(), "copies": copies})
        return
    record(f"asset {asset.id}", asset.to_dict())
    table(
        f"{len(copies)} cop(ies) issued",
        ("owner", "output", "SNR dB", "issued"),
        [
            (c["owner_id"], c["output"],
             f"{c['snr_db']:.1f}" if c["snr_db"] is not None else None, c["issued_at"])
            for c in copies
        ],
    )


@app.command("reindex")
def reindex(
    ctx: typer.Context,
    asset_ids: Annotated[list[str] | None, typer.Argument(metavar="[ASSET]...")] = None,
    path: Annotated[
        Path | None,
        typer.Option("--from", "--path",
                     help="The original file (checked against the asset's hash)."),
    ] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Build the registration reference of assets from their original file (default: every
    asset without one, read from the path it was registered from)."""
    from meshmark.pipeline.errors import ReindexError
    from meshmark.pipeline.reindex import reindex as run

    settings = state(ctx).settings()
    with state(ctx).repository(settings) as repo:
        results = run(repo, list(asset_ids or []), settings=settings, path=path)
    if as_json:
        print_json([r.to_dict() for r in results])
    else:
        table(
            f"{len(results)} asset(s)",
            ("id", "source", "reference bytes", "error"),
            [(r.asset_id, r.source, r.reference_bytes or None, r.error) for r in results],
        )
    failed = [r for r in results if r.error is not None]
    if failed:
        raise ReindexError(
            f"{len(failed)} of {len(results)} asset(s) not reindexed; first: {failed[0].error}"
        )
