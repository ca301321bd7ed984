"""What every command shares: the global options, the settings and registry they open, output.

People get rich tables on stdout; scripts get ``--json`` (plain ``json.dumps``, one document).
Errors never come through here: :func:`meshmark.pipeline.cli.main` prints them in one line.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.table import Table

if TYPE_CHECKING:  # the use cases are imported lazily: `meshmark owners list` stays quick
    from meshmark.db.repository import Repository
    from meshmark.pipeline.config import Settings

console = Console()

JSON_OPTION = typer.Option("--json", help="Print JSON for scripts instead of tables.")


@dataclass
class CliState:
    """The global options of one invocation (``meshmark [--db URL] [--home DIR] ...``)."""

    db: str | None = None
    home: Path | None = None
    config: Path | None = None
    debug: bool = False

    def settings(self, **overrides: Any) -> Settings:
        """The settings with these flags on top (see :mod:`meshmark.pipeline.config`)."""
        from meshmark.pipeline.config import load_settings

        return load_settings(
            home=self.home, db_url=self.db, config_file=self.config,
            **overrides,
        )

    @contextmanager
    def repository(self, settings: Settings | None = None) -> Iterator[Repository]:
        """The open registry (closed on exit); a missing one is a RegistryError."""
        from meshmark.pipeline.connect import open_repository

        repo = open_repository(settings or self.settings())
        try:
            yield repo
        finally:
            repo.close()


def refuse_meshmark_state(path: Path, settings: Settings) -> None:
    """Refuse an output path (``export``, ``--report``, ``report public-key --out``) that would
    replace meshmark's own state: any existing file directly in the home (the master key, the
    registry, the report-signing key, meshmark.toml), the SQLite registry and its journal files
    wherever ``--db`` puts them, the config file. Overwriting the master key with a backup loses
    every asset key at once."""
    from sqlalchemy.engine import make_url

    from meshmark.core.errors import MeshmarkError

    real = Path(os.path.abspath(path)).resolve()
    protected: set[Path] = set()
    if settings.config_file is not None:
        protected.add(Path(settings.config_file).resolve())
    url = make_url(settings.db_url)
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
        db = Path(url.database).resolve()
        protected |= {db, *(db.with_name(db.name + end) for end in ("-wal", "-shm", "-journal"))}
    in_home = real.parent == Path(settings.home).resolve() and (
        real.exists() or real.name in ("master.key", "registry.db", "report-signing.pem"))
    if in_home or real in protected:
        raise MeshmarkError(
            "would overwrite meshmark's own state (master key, registry, signing key or "
            "settings); write it elsewhere", str(path),
        )


def one_line(text: str) -> str:
    """``text`` as one printable line: control characters (a newline in a file name), bidi
    overrides and undecodable bytes of a file name are shown escaped, never acted on."""
    text = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    out = []
    for char in text:
        if char.isprintable() or char == " ":
            out.append(char)
        else:
            out.append(char.encode("unicode_escape").decode("ascii"))
    return "".join(out)


def state(ctx: typer.Context) -> CliState:
    """The invocation's global options (set by the root callback)."""
    obj = ctx.find_root().obj
    return obj if isinstance(obj, CliState) else CliState()


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def print_json(document: Any) -> None:
    """One JSON document on stdout (NaN/inf become null: strict JSON parsers reject them)."""
    typer.echo(json.dumps(_jsonable(document), indent=2, sort_keys=False))


def table(title: str, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """A rich table on stdout."""
    out = Table(title=title, title_justify="left")
    for column in columns:
        out.add_column(column, overflow="fold")  # ids must stay copyable, never '…'
    for row in rows:
        out.add_row(*("" if v is None else str(v) for v in row))
    console.print(out)


def record(title: str, fields: dict[str, Any]) -> None:
    """One record as a two-column table."""
    table(title, ("field", "value"), fields.items())


def probability(p: float | None) -> str:
    """A false-alarm probability for people: 3 significant digits, tiny ones as powers of 10."""
    if p is None:
        return "-"
    if p == 0.0:
        return "< 1e-300"
    return f"{p:.3g}"
