"""``meshmark init``, ``export``, ``import`` and ``audit``: the registry as a whole."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from meshmark.pipeline.cli.common import (
    JSON_OPTION,
    print_json,
    probability,
    record,
    refuse_meshmark_state,
    state,
    table,
)


def init(ctx: typer.Context, as_json: Annotated[bool, JSON_OPTION] = False) -> None:
    """Create (or upgrade) the registry and the master key; safe to repeat."""
    from meshmark.pipeline.admin import init_registry

    result = init_registry(state(ctx).settings())
    if as_json:
        print_json(result)
    else:
        record("registry ready", result)


def export(
    ctx: typer.Context,
    path: Annotated[Path, typer.Argument(help="JSON file to write (asset keys stay encrypted).")],
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Back the whole registry up to one JSON file."""
    cli = state(ctx)
    settings = cli.settings()
    refuse_meshmark_state(path, settings)
    with cli.repository(settings) as repo:
        counts = repo.export_registry(path)
    if as_json:
        print_json({"path": str(path), "rows": counts})
    else:
        table(f"exported to {path}", ("table", "rows"), counts.items())


def import_(
    ctx: typer.Context,
    path: Annotated[Path, typer.Argument(help="A file written by `meshmark export`.")],
    source_key_file: Annotated[
        Path | None,
        typer.Option(help="The exporting registry's master key file, to re-seal its keys."),
    ] = None,
    allow_foreign_master_key: Annotated[
        bool, typer.Option(help="Store keys sealed under another master key as they are.")
    ] = False,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Merge an export into this registry (rows already present are skipped)."""
    from meshmark.pipeline.admin import import_registry

    with state(ctx).repository() as repo:
        counts = import_registry(
            repo, path, source_key_file=source_key_file,
            allow_foreign_master_key=allow_foreign_master_key,
        )
    if as_json:
        print_json({"path": str(path), "added": counts})
    else:
        table(f"imported {path}", ("table", "rows added"), counts.items())


def audit(
    ctx: typer.Context,
    limit: Annotated[int, typer.Option(min=1, help="How many scans, newest first.")] = 20,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Show the most recent scans (the audit log)."""
    with state(ctx).repository() as repo:
        scans = repo.recent_scans(limit)
    if as_json:
        print_json([s.to_dict() for s in scans])
        return
    table(
        f"{len(scans)} recent scan(s)",
        ("when", "file", "verdict", "asset", "owner", "false alarm p"),
        [
            (s.to_dict()["scanned_at"], s.file_name, s.verdict, s.best_asset_id,
             s.best_owner_id, probability(s.false_alarm_probability))
            for s in scans
        ],
    )


def register(app: typer.Typer) -> None:
    """Add these commands to the root app."""
    app.command("init")(init)
    app.command("export")(export)
    app.command("import")(import_)
    app.command("audit")(audit)
