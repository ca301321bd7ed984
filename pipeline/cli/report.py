"""``meshmark report verify`` and ``report public-key``: checking evidence reports."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from meshmark.pipeline.cli.common import (
    JSON_OPTION,
    print_json,
    record,
    refuse_meshmark_state,
    state,
)

app = typer.Typer(
    help="Check evidence reports (written by scan/verify --report).", no_args_is_help=True
)

EXIT_VALID, EXIT_ALTERED = 0, 1


@app.command("verify")
def verify(
    ctx: typer.Context,
    path: Annotated[Path, typer.Argument(metavar="PATH.html", help="A report to check.")],
    public_key: Annotated[
        Path | None,
        typer.Option(
            "--public-key",
            help="Check against this exported public key (PEM) instead of the home's signing key.",
        ),
    ] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Check a report's signature: exit 0 valid, 1 altered, 2 error."""
    from meshmark.pipeline.report import verify_report

    settings = state(ctx).settings() if public_key is None else None
    checked = verify_report(path, settings=settings, public_key_file=public_key)
    if as_json:
        print_json({"path": str(path), "valid": checked.valid})
    elif checked.valid:
        typer.echo(f"{path}: valid (signed by key {checked.key_id})")
    else:
        typer.echo(f"{path}: NOT valid: {checked.reason}")
    raise typer.Exit(EXIT_VALID if checked.valid else EXIT_ALTERED)


@app.command("public-key")
def public_key(
    ctx: typer.Context,
    out: Annotated[
        Path | None, typer.Option("--out", help="Also write the PEM to this file.")
    ] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Print the public key reports are signed with (PEM; created with the key if missing).

    ``--out`` must name a file in an existing folder, as ``--report`` and ``export`` do."""
    from meshmark.pipeline.report import check_writable, signing
    from meshmark.plugins.formats.base import atomic_write_bytes

    settings = state(ctx).settings()
    if out is not None:
        refuse_meshmark_state(out, settings)
        check_writable(out, "the public key")
    home = settings.home
    pem = signing.public_key_pem(home)
    fingerprint = signing.key_id(signing.public_key(home))
    if out is not None:
        atomic_write_bytes(out, pem.encode("ascii"))
    if as_json:
        print_json(
            {"key_id": fingerprint, "public_key_pem": pem, **({"out": str(out)} if out else {})}
        )
    elif out is not None:
        record("report public key", {"key_id": fingerprint, "out": out})
    else:
        typer.echo(pem, nl=False)


def register(root: typer.Typer) -> None:
    """Add the ``report`` group to the root app."""
    root.add_typer(app, name="report")
