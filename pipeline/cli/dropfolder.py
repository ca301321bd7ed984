"""``meshmark watch``, ``batch`` and ``status``: the drop-folder daemon, one-off runs, the queue.

Thin: parse, call :mod:`meshmark.pipeline.daemon` / :mod:`meshmark.pipeline.batch` or the
journal, print. ``watch`` always logs JSON lines on stdout (one event per line).
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated, Any

import typer

from meshmark.pipeline.cli.common import JSON_OPTION, console, print_json, state, table

STABILITY_OPTION = typer.Option(
    "--stability", help="Seconds a dropped file must stay unchanged (default 5)."
)
EXECUTOR_OPTION = typer.Option("--executor", help="inprocess (default) or celery.")
WORKERS_OPTION = typer.Option("--workers", help="Local worker processes (default 2).")
BITS_OPTION = typer.Option(
    "--bits", help="Payload bits of new assets, 8-4096 (default from settings: 64)."
)


def watch(
    ctx: typer.Context,
    inbox: Annotated[Path, typer.Argument(help="INBOX: files arrive as <owner-id>/<path>.")],
    out: Annotated[Path, typer.Option("--out", help="OUTBOX: copies go to <owner-id>/<path>.")],
    stability: Annotated[float | None, STABILITY_OPTION] = None,
    executor: Annotated[str | None, EXECUTOR_OPTION] = None,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    bits: Annotated[int | None, BITS_OPTION] = None,
    keep_inputs: Annotated[
        bool, typer.Option("--keep-inputs", help="Leave delivered inputs in the INBOX.")
    ] = False,
    as_json: Annotated[  # noqa: ARG001 - DESIGN.md's `--json`; the log is JSON lines anyway
        bool, typer.Option("--json", help="Accepted for scripts: the log is always JSON lines.")
    ] = False,
) -> None:
    """Run the drop-folder daemon until SIGTERM or SIGINT (JSON log lines on stdout)."""
    from meshmark.pipeline.daemon import watch as run_daemon

    cli = state(ctx)
    settings = cli.settings(
        stability_seconds=stability, executor=executor, workers=workers, n_bits=bits
    )
    stop = threading.Event()

    def request_stop(signum: int, _frame: Any) -> None:
        stop.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        with cli.repository(settings) as repo:
            run_daemon(inbox, out, settings=settings, repo=repo, stop=stop,
                       archive=not keep_inputs)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def batch(
    ctx: typer.Context,
    folder: Annotated[Path, typer.Argument(metavar="DIR", help="Models to mark.")],
    out: Annotated[Path, typer.Option("--out", help="OUTBOX: copies go to <owner-id>/<path>.")],
    owners: Annotated[
        list[str] | None,
        typer.Option("--owner", help="Owner id (repeat); none: DIR has <owner-id>/<path>."),
    ] = None,
    executor: Annotated[str | None, EXECUTOR_OPTION] = None,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    bits: Annotated[int | None, BITS_OPTION] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Mark every model under DIR once, in parallel, and print a summary."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from meshmark.pipeline.batch import run_batch

    cli = state(ctx)
    settings = cli.settings(executor=executor, workers=workers, n_bits=bits)
    with cli.repository(settings) as repo, Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), console=console, disable=as_json, transient=as_json,
    ) as bar:
        task = bar.add_task("marking", total=None)
        summary = run_batch(
            folder, out, owner_ids=owners or None, settings=settings, repo=repo,
            on_planned=lambda total: bar.update(task, total=total),
            progress=lambda _outcome: bar.advance(task),
        )
    document = summary.to_dict()
    if as_json:
        print_json(document)
    else:
        table(
            f"batch {folder}: {summary.delivered} delivered in {summary.seconds:.1f} s",
            ("files", "jobs", "delivered", "skipped", "failed", "refused", "models/min",
             "vertices/s", "workers"),
            [(summary.files, summary.jobs, summary.delivered, summary.skipped, summary.failed,
              summary.refused, f"{summary.models_per_minute:.1f}",
              f"{summary.vertices_per_second:.0f}", summary.workers)],
        )
        if summary.failures:
            table("failures", ("file", "owner", "reason"),
                  [(f["file"], f["owner_id"], f["error"]) for f in summary.failures])
    if summary.failed or summary.refused:
        raise typer.Exit(2)


def status(
    ctx: typer.Context,
    limit: Annotated[int, typer.Option("--limit", min=1, help="Recent failures to show.")] = 10,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Queue counts of the job journal and the most recent failures."""
    with state(ctx).repository() as repo:
        counts = repo.journal.counts()
        failures = repo.journal.recent_failures(limit)
    if as_json:
        print_json({"counts": counts, "recent_failures": [j.to_dict() for j in failures]})
        return
    table("jobs", tuple(counts), [tuple(counts.values())])
    if failures:
        table("recent failures", ("job", "file", "owner", "when", "reason"),
              [(j.id, j.input_path, j.owner_id, j.updated_at, j.error) for j in failures])


def register(app: typer.Typer) -> None:
    """Add ``watch``, ``batch`` and ``status`` to the root app."""
    app.command("watch")(watch)
    app.command("batch")(batch)
    app.command("status")(status)
