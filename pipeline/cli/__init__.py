"""The ``meshmark`` command line (typer + rich).

``meshmark [--db URL] [--home DIR] [--config FILE] [--debug] COMMAND ...``. Commands are thin:
parse, call a use case of :mod:`meshmark.pipeline`, print a rich table or ``--json``. Exit codes:
0 success (``scan``/``verify``: match), 1 no match, 2 any error; an error is one line on stderr,
``meshmark: <file>: <reason>``, with a traceback only under ``--debug``.

Adding commands: a module ``meshmark.pipeline.cli.<name>`` listed in :data:`COMMAND_MODULES`
defines ``register(app)`` and calls ``app.command(...)`` or ``app.add_typer(...)`` there (the
``owners``, ``assets`` and ``keys`` groups are typer sub-apps added below).
"""

from __future__ import annotations

import importlib
import inspect
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer

from meshmark.core.errors import MeshmarkError
from meshmark.pipeline.cli import assets, keys, owners, startup
from meshmark.pipeline.cli.common import CliState, one_line

COMMAND_MODULES = (
    "meshmark.pipeline.cli.admin",
    "meshmark.pipeline.cli.marking",
    "meshmark.pipeline.cli.demo",
    "meshmark.pipeline.cli.dropfolder",
    "meshmark.pipeline.cli.report",
)
EXIT_ERROR = 2
NOISY_LIBRARIES = ("numba", "matplotlib", "PIL")  # kept at WARNING under --debug
# click's usage errors, reached through typer (which vendors click from 0.26 on).
_USAGE_ERROR: type[Exception] = typer.BadParameter.__mro__[1]  # click's UsageError

app = typer.Typer(
    name="meshmark",
    help="Invisible per-customer watermarks in 3D models, and the scan that names the customer.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,  # main() prints errors in one line
    add_completion=False,
)
app.add_typer(owners.app, name="owners")
app.add_typer(assets.app, name="assets")
app.add_typer(keys.app, name="keys")

_debug = False


@app.callback()
def root(
    ctx: typer.Context,
    db: Annotated[
        str | None,
        typer.Option("--db", help="Registry URL (SQLAlchemy); env MESHMARK_DB."),
    ] = None,
    home: Annotated[
        Path | None,
        typer.Option("--home", help="Home directory (default ~/.meshmark); env MESHMARK_HOME."),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="TOML config file; env MESHMARK_CONFIG."),
    ] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Debug logs and tracebacks.")] = False,
) -> None:
    """Invisible per-customer watermarks in 3D models, and the scan that names the customer."""
    global _debug
    _debug = debug
    configure_logging(debug)
    ctx.obj = CliState(db=db, home=home, config=config, debug=debug)


class _OneLineFormatter(logging.Formatter):
    """Each record is one line: a file name's newline cannot forge a second record."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if record.exc_info:  # --debug tracebacks stay readable
            return text
        return one_line(text)


def configure_logging(debug: bool) -> None:
    """Warnings (debug: everything but the compiler's and plotting libraries' own chatter) on
    stderr; no module logs key material (see meshmark.db).

    Python warnings (numpy's overflow notes on a hostile mesh) go to the log: shown under
    ``--debug`` only, so an error stays one line.
    """
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_OneLineFormatter("meshmark: %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=logging.DEBUG if debug else logging.WARNING, handlers=[handler],
                        force=True)
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.DEBUG if debug else logging.ERROR)
    for chatty in NOISY_LIBRARIES:  # their DEBUG is thousands of compiler and font lines
        logging.getLogger(chatty).setLevel(logging.WARNING)


def reflowed(doc: str) -> str:
    """A docstring as help text: its paragraphs each on one line (rich wraps them to the
    terminal; this typer keeps a docstring's own line breaks, so the help came out ragged)."""
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(p if p.startswith("\b") else " ".join(p.split()) for p in paragraphs)


def _reflow_help(group: typer.Typer) -> None:
    for command in group.registered_commands:
        if command.help is None and command.callback is not None and command.callback.__doc__:
            command.help = reflowed(command.callback.__doc__)
    for sub in group.registered_groups:
        if sub.typer_instance is not None:
            _reflow_help(sub.typer_instance)


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(app)
    _reflow_help(app)


_register_commands()


def error_line(err: BaseException) -> str:
    """The one line an error becomes on stderr."""
    if isinstance(err, MeshmarkError):
        return one_line(f"meshmark: {err}")
    reason = " ".join(str(err).split())
    return one_line(
        f"meshmark: internal error: {type(err).__name__}{': ' + reason if reason else ''}"
    )


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: run the app, turn every error into one line and exit 2.

    Without ``argv`` (the console script, ``python -m``) the command is the process's last:
    its objects are frozen before the interpreter's exit (:func:`.startup.before_exit`), and
    the memory it frees is kept for its next arrays (:func:`.startup.keep_freed_memory`)
    unless the command runs until stopped (``watch``: a daemon would hold its peak for good)."""
    if argv is None and command_word(sys.argv[1:]) not in LONG_RUNNING:
        startup.keep_freed_memory()
    try:
        _run(argv)
    finally:
        if argv is None:
            startup.before_exit()


# commands that run until stopped, and the root options that take a value
LONG_RUNNING = frozenset({"watch"})
_VALUED_ROOT_OPTIONS = frozenset({"--db", "--home", "--config"})


def command_word(args: list[str]) -> str | None:
    """The command a command line names ("scan" of ``--db URL scan x.ply``), or None."""
    skip = False
    for arg in args:
        if skip:
            skip = False
        elif arg in _VALUED_ROOT_OPTIONS:
            skip = True
        elif not arg.startswith("-"):
            return arg
    return None


def usage_error_line(err: Exception) -> str:
    """The one line a usage error (missing argument, unknown option, bad value) becomes."""
    context = getattr(err, "ctx", None)
    command = context.command_path if context is not None else "meshmark"
    where = command.partition(" ")[2]  # "scan", "owners add"; empty for the root
    message = " ".join(str(getattr(err, "format_message", err.__str__)()).split())
    return one_line(f"meshmark: {where + ': ' if where else ''}{message} "
                    f"(see '{command} --help')")


def _run(argv: list[str] | None) -> None:
    try:
        # Not standalone: click would print its usage errors as a multi-line box.
        code = app(args=argv, prog_name="meshmark", standalone_mode=False)
    except SystemExit:
        raise
    except _USAGE_ERROR as err:
        if type(err).__name__ != "NoArgsIsHelpError":  # that one has printed the help already
            typer.echo(usage_error_line(err), err=True)
        sys.exit(EXIT_ERROR)
    except KeyboardInterrupt:
        typer.echo("meshmark: interrupted", err=True)
        sys.exit(130)
    except Exception as err:
        if _debug:
            raise
        typer.echo(error_line(err), err=True)
        sys.exit(EXIT_ERROR)
    sys.exit(code if isinstance(code, int) else 0)  # typer.Exit(n) comes back as n
