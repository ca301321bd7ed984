"""The progress bar of a crawl (``meshmark scan FILE...``): on stderr, for people only.

Files done / total and files per second since the start. While it is shown, stderr lines (a
file's error, a worker's warning) print above it instead of through it.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
)
from rich.text import Text

Advance = Callable[[], None]
Say = Callable[[str], None]


def wanted(n_files: int, as_json: bool) -> bool:
    """A bar for several files when stderr is a terminal, unless JSON goes to a pipe or file."""
    if n_files < 2 or not sys.stderr.isatty():
        return False
    return not as_json or sys.stdout.isatty()


class _FilesPerSecond(ProgressColumn):
    def render(self, task: Task) -> Text:
        elapsed = task.finished_time if task.finished else task.elapsed
        if not elapsed or not task.completed:
            return Text("- files/s", style="progress.data.speed")
        return Text(f"{task.completed / elapsed:.1f} files/s", style="progress.data.speed")


@contextmanager
def scan_progress(total: int, show: bool) -> Iterator[tuple[Advance, Say]]:
    """``(advance, say)``: count one file done; print one line on stderr."""
    if not show:
        yield (lambda: None), (lambda line: typer.echo(line, err=True))
        return
    console = Console(stderr=True)
    progress = Progress(
        TextColumn("scanning"), BarColumn(), MofNCompleteColumn(), TextColumn("files"),
        _FilesPerSecond(), TimeElapsedColumn(), console=console,
    )
    task = progress.add_task("scan", total=total)
    real_stderr = sys.stderr
    with progress:  # sys.stderr is now rich's proxy, which prints above the bar
        moved = [h for h in logging.getLogger().handlers
                 if isinstance(h, logging.StreamHandler) and h.stream is real_stderr]
        for handler in moved:
            handler.setStream(sys.stderr)
        try:
            yield (
                lambda: progress.advance(task),
                lambda line: console.print(line, markup=False, highlight=False, emoji=False,
                                           soft_wrap=True),
            )
        finally:
            for handler in moved:
                handler.setStream(real_stderr)
