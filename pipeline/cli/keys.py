"""``meshmark keys rotate-master``: the master key that seals every asset key."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from meshmark.pipeline.cli.common import JSON_OPTION, print_json, record, state

app = typer.Typer(help="Manage the master key (key material is never printed).",
                  no_args_is_help=True)


@app.command("rotate-master")
def rotate_master(
    ctx: typer.Context,
    new_key_file: Annotated[
        Path | None,
        typer.Option(
            help="Write the new key here (base64, mode 0600). Required when the master key "
            "comes from MESHMARK_MASTER_KEY; otherwise the home's key file is replaced."
        ),
    ] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Re-seal every asset key under a fresh master key, in one transaction."""
    from meshmark.pipeline.admin import rotate_master_key

    with state(ctx).repository() as repo:
        result = rotate_master_key(repo, new_key_file)
    if as_json:
        print_json(result)
    else:
        record("master key rotated", result)
