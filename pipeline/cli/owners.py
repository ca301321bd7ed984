"""``meshmark owners add/list/show/disable``: the customers copies are issued to."""

from __future__ import annotations

from typing import Annotated

import typer

from meshmark.pipeline.cli.common import JSON_OPTION, print_json, record, state, table

app = typer.Typer(help="Manage owners (the customers copies are marked for).", no_args_is_help=True)


@app.command("add")
def add(
    ctx: typer.Context,
    owner_id: Annotated[str, typer.Argument(metavar="ID", help=(
        "The customer's own identifier, also its folder name under every OUTBOX: "
        "letters, digits and - _ . @, not starting with a dot, at most 200 characters "
        "(255 UTF-8 bytes), Unicode NFC, no control or bidi characters."))],
    name: Annotated[str | None, typer.Option(help="Display name.")] = None,
    email: Annotated[str | None, typer.Option(help="Contact e-mail.")] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Register an owner (see ID for the characters an owner id may use)."""
    with state(ctx).repository() as repo:
        owner = repo.add_owner(owner_id, name=name, email=email)
    if as_json:
        print_json(owner.to_dict())
    else:
        record(f"owner {owner.id} added", owner.to_dict())


@app.command("list")
def list_owners(
    ctx: typer.Context,
    status: Annotated[
        str | None, typer.Option(help="Only 'active' or 'disabled' owners.")
    ] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """List every owner."""
    with state(ctx).repository() as repo:
        owners = repo.list_owners(status)
    if as_json:
        print_json([o.to_dict() for o in owners])
        return
    table(
        f"{len(owners)} owner(s)",
        ("id", "name", "email", "status", "created"),
        [(o.id, o.name, o.email, o.status, o.to_dict()["created_at"]) for o in owners],
    )


@app.command("show")
def show(
    ctx: typer.Context,
    owner_id: Annotated[str, typer.Argument(metavar="ID")],
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Show an owner and the copies issued to it."""
    with state(ctx).repository() as repo:
        owner = repo.get_owner(owner_id)
        issues = repo.issues_for_owner(owner_id)
    copies = [
        {"asset_id": i.asset_id, "output": i.output_path, "output_sha256": i.output_sha256,
         "issued_at": i.to_dict()["issued_at"]}
        for i in issues
    ]
    if as_json:
        print_json({**owner.to_dict(), "copies": copies})
        return
    record(f"owner {owner.id}", owner.to_dict())
    table(
        f"{len(copies)} cop(ies) issued",
        ("asset", "output", "issued"),
        [(c["asset_id"], c["output"], c["issued_at"]) for c in copies],
    )


@app.command("disable")
def disable(
    ctx: typer.Context,
    owner_id: Annotated[str, typer.Argument(metavar="ID")],
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Stop issuing copies to an owner (its past copies still scan to it)."""
    with state(ctx).repository() as repo:
        owner = repo.disable_owner(owner_id)
    if as_json:
        print_json(owner.to_dict())
    else:
        record(f"owner {owner.id} disabled", owner.to_dict())
