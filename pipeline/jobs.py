"""Jobs: where a dropped file's copies go, and the journal work one job does.

A job is one (input file, owner, output file) row of the registry's journal
(:meth:`~meshmark.db.repository.Repository.enqueue_job`). The daemon and ``meshmark batch`` plan
jobs here; an executor (:mod:`meshmark.plugins.executors`) runs :func:`run_job` somewhere; the
journal says what happened, so a restart or a redelivered Celery task repeats nothing done and
skips nothing pending.

Planning: ``INBOX/<owner-id>/<relative path>`` becomes ``OUTBOX/<owner-id>/<relative path>``
(:func:`plan_inbox_file`); a batch folder with explicit owners gives
``OUTBOX/<owner-id>/<relative path>`` for every owner (:func:`plan_folder`). A path that leaves its
root through ``..`` or a symlink is an :class:`~meshmark.core.errors.UnsafePathError`.

Exactly once: :func:`claim_job` takes a job atomically (a conditional UPDATE, pending -> running),
a heartbeat keeps a running job's ``updated_at`` fresh, and a running job whose heartbeat is older
than :data:`LEASE_SECONDS` belongs to a dead worker and may be claimed again. Outputs are
deterministic for a given asset key and recorded idempotently, so redoing a half-finished job
writes the same bytes and finds its issue record already there.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import and_, or_, select, update

from meshmark.core.errors import MeshmarkError, RegistryError, UnsafePathError
from meshmark.db.models import JOB_DONE, JOB_FAILED, JOB_PENDING, JOB_RUNNING, Job, utcnow
from meshmark.db.owner_ids import owner_id_problem
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.files import sha256_file

# A running job's heartbeat interval, and the silence after which its worker counts as dead.
HEARTBEAT_SECONDS = 3.0
LEASE_SECONDS = 20.0

# Names a copier uses while a file is still arriving, or that are not models at all.
IGNORED_PREFIXES = (".", "~")
IGNORED_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", ".swp", ".reason.txt")

# JobOutcome.state values besides the journal's done/failed.
OUTCOME_BUSY = "busy"  # another live worker holds the job
OUTCOME_ABANDONED = "abandoned"  # stopped on shutdown; back to pending


@dataclass(frozen=True)
class JobPlan:
    """One unit of work before it is journaled: an input, an owner, where the copy goes."""

    input_path: Path
    owner_id: str
    output_path: Path
    relative_path: Path


@dataclass(frozen=True)
class JobOutcome:
    """What running a job did, as the executors hand it back and the logs print it.

    ``noop`` is true when the journal already had the job done (a redelivery or a restart);
    ``permanent`` says a failure is the input's fault (quarantine it), not the system's.
    """

    job_id: int
    state: str
    owner_id: str | None = None
    input_path: str | None = None
    output_path: str | None = None
    asset_id: str | None = None
    n_vertices: int = 0
    error: str | None = None
    permanent: bool = False
    noop: bool = False
    seconds: float = 0.0
    worker: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (a Celery result, a log event)."""
        return asdict(self)


# ------------------------------------------------------------------------------ paths


def is_ignored(path: Path) -> bool:
    """Hidden, temporary and partial files: a copier is still at work, or they are not models."""
    name = path.name
    return name.startswith(IGNORED_PREFIXES) or name.lower().endswith(IGNORED_SUFFIXES)


def inside(root: Path, path: Path) -> Path:
    """``path`` relative to ``root``, refusing ``..`` and symlinks that lead out of ``root``.

    Lexical first (a ``..`` component is refused even when it would land inside), then resolved,
    so a symlinked file or folder pointing elsewhere is caught too.
    """
    root_abs = Path(os.path.abspath(root))
    path_abs = Path(os.path.abspath(path)) if not Path(path).is_absolute() else Path(path)
    if ".." in Path(path).parts:
        raise UnsafePathError("path contains '..'", str(path))
    try:
        relative = path_abs.relative_to(root_abs)
    except ValueError:
        raise UnsafePathError(f"path is outside {root_abs}", str(path)) from None
    real_root = root_abs.resolve()
    # Check the deepest existing ancestor: an output's folders may not exist yet.
    probe = path_abs
    while not probe.exists() and not probe.is_symlink() and probe != root_abs:
        probe = probe.parent
    real = probe.resolve()
    if real != real_root and real_root not in real.parents:
        raise UnsafePathError(f"symlink leads outside {real_root} (to {real})", str(path))
    return relative


def plan_inbox_file(inbox: Path, outbox: Path, path: Path) -> JobPlan:
    """``INBOX/<owner>/<rel>`` -> ``OUTBOX/<owner>/<rel>``, both checked to stay in their roots."""
    relative = inside(inbox, path)
    if len(relative.parts) < 2:
        raise UnsafePathError("a file must be inside INBOX/<owner-id>/", str(path))
    owner_id, rest = relative.parts[0], Path(*relative.parts[1:])
    problem = owner_id_problem(owner_id)
    if problem is not None:
        raise UnsafePathError(f"invalid owner id {ascii(owner_id)[:80]}: {problem}", str(path))
    output = Path(os.path.abspath(outbox)) / owner_id / rest
    inside(outbox, output)
    return JobPlan(Path(os.path.abspath(path)), owner_id, output, rest)


def plan_folder(
    folder: Path, outbox: Path, owner_ids: list[str] | None
) -> tuple[list[JobPlan], list[tuple[Path, str]]]:
    """Every job of a batch run, and the files refused (with the reason).

    With owners: each model under ``folder`` goes to every owner at ``OUTBOX/<owner>/<rel>``.
    Without: ``folder`` has the INBOX layout, ``<owner>/<rel>``.
    """
    plans: list[JobPlan] = []
    refused: list[tuple[Path, str]] = []
    for path in walk_models(folder):
        try:
            if owner_ids:
                relative = inside(folder, path)
                for owner_id in dict.fromkeys(owner_ids):
                    output = Path(os.path.abspath(outbox)) / owner_id / relative
                    inside(outbox, output)
                    plans.append(JobPlan(Path(os.path.abspath(path)), owner_id, output, relative))
            else:
                plans.append(plan_inbox_file(folder, outbox, path))
        except UnsafePathError as exc:
            refused.append((path, exc.reason))
    return plans, refused


def walk_models(folder: Path) -> Iterator[Path]:
    """Candidate files under ``folder`` in a stable order, skipping hidden and temporary names.

    Symlinked entries are yielded (not followed) so the caller refuses them by name.
    """
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not is_ignored(Path(d)))
        for name in sorted(filenames):
            path = Path(dirpath) / name
            if not is_ignored(path):
                yield path


def _free_name(target: Path) -> Path:
    """``target``, or with ``.1``, ``.2``... before the suffix if taken: never overwrite."""
    candidate, n = target, 0
    while candidate.exists() or candidate.is_symlink():
        n += 1
        candidate = target.with_name(f"{target.stem}.{n}{target.suffix}")
    return candidate


def move_aside(path: Path, root: Path, folder: Path) -> Path:
    """Move ``path`` (relative to ``root``) under ``folder`` keeping its relative place; bytes kept.

    ``os.replace`` within one file system; a copy then unlink across file systems.
    """
    try:
        relative = Path(os.path.abspath(path)).relative_to(Path(os.path.abspath(root)))
    except ValueError:
        relative = Path(path.name)
    target = _free_name(folder / relative)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(path, target)
    except OSError:
        shutil.move(str(path), str(target))
    return target


def quarantine(path: Path, root: Path, folder: Path, reason: str) -> Path:
    """Move a refused input to quarantine, ``<name>.reason.txt`` beside it; returns its place."""
    target = move_aside(path, root, folder)
    reason_file = target.with_name(target.name + ".reason.txt")
    reason_file.write_text(f"{path}\n{reason}\n", encoding="utf-8")
    return target


def sweep_temp_outputs(output: Path) -> int:
    """Remove temporary files a killed writer left beside ``output`` (``.<name>.*.tmp``)."""
    if not output.parent.is_dir():
        return 0
    removed = 0
    for leftover in output.parent.glob(f".{output.name}.*.tmp"):
        leftover.unlink(missing_ok=True)
        removed += 1
    return removed


# ------------------------------------------------------------------------------ journal


def worker_name() -> str:
    """This process as the journal names a job's holder: ``host:pid``."""
    return f"{socket.gethostname()}:{os.getpid()}"


def enqueue(repo: Repository, plan: JobPlan, input_sha256: str | None = None) -> Job:
    """Journal a plan (the same input bytes, owner and output return the existing job)."""
    return repo.enqueue_job(
        input_path=str(plan.input_path),
        input_sha256=input_sha256 or sha256_file(plan.input_path),
        owner_id=plan.owner_id,
        output_path=str(plan.output_path),
    )


def claim_job(repo: Repository, job_id: int, worker: str, lease: float = LEASE_SECONDS) -> bool:
    """Take this job if it is pending, or running under a heartbeat older than ``lease``.

    One conditional UPDATE, so two workers handed the same job (a redelivered Celery message)
    cannot both win: the second finds the row already changed.
    """
    now = utcnow()
    statement = (
        update(Job)
        .where(
            Job.id == job_id,
            or_(
                Job.state == JOB_PENDING,
                and_(Job.state == JOB_RUNNING, Job.updated_at < now - timedelta(seconds=lease)),
            ),
        )
        .values(state=JOB_RUNNING, worker=worker, attempts=Job.attempts + 1, updated_at=now)
        .execution_options(synchronize_session=False)
    )
    with repo.registry.write() as session:
        return int(session.execute(statement).rowcount or 0) == 1


def touch_job(repo: Repository, job_id: int, worker: str) -> bool:
    """Heartbeat: refresh a running job we hold; False if someone else took it over."""
    statement = (
        update(Job)
        .where(Job.id == job_id, Job.state == JOB_RUNNING, Job.worker == worker)
        .values(updated_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    with repo.registry.write() as session:
        return int(session.execute(statement).rowcount or 0) == 1


def release_jobs(repo: Repository, job_ids: Iterable[int]) -> int:
    """Give abandoned running jobs back to the queue (shutdown, a killed pool process)."""
    ids = list(job_ids)
    if not ids:
        return 0
    statement = (
        update(Job)
        .where(Job.id.in_(ids), Job.state == JOB_RUNNING)
        .values(state=JOB_PENDING, worker=None, updated_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    with repo.registry.write() as session:
        return int(session.execute(statement).rowcount or 0)


def running_jobs(repo: Repository) -> list[Job]:
    """Every job the journal says is running (restart: whose holder is gone?)."""
    with repo.registry.read() as session:
        return list(session.scalars(select(Job).where(Job.state == JOB_RUNNING)))


def reset_dead_local_workers(repo: Repository) -> int:
    """On start-up: jobs held by processes of this host that no longer exist go back to pending.

    Remote holders are left to their heartbeat lease: only this host can tell its pids are dead.
    """
    host = socket.gethostname()
    dead: set[str] = set()
    for job in running_jobs(repo):
        name = job.worker or ""
        if name.rpartition(":")[0] != host:
            continue
        pid = name.rpartition(":")[2]
        if pid.isdigit() and not _pid_alive(int(pid)):
            dead.add(name)
    return sum(repo.reset_running_jobs(worker=name) for name in sorted(dead))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _Heartbeat:
    """Background refresh of a running job's ``updated_at`` while the work goes on."""

    def __init__(self, repo: Repository, job_id: int, worker: str) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, args=(repo, job_id, worker), daemon=True, name=f"heartbeat-{job_id}"
        )

    def _beat(self, repo: Repository, job_id: int, worker: str) -> None:
        while not self._stop.wait(HEARTBEAT_SECONDS):
            # A busy registry: the next beat tries again, the lease is generous.
            with contextlib.suppress(RegistryError):
                touch_job(repo, job_id, worker)

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join(timeout=HEARTBEAT_SECONDS + 1)


def run_job(
    job_id: int, *, settings: Settings, repo: Repository, worker: str | None = None
) -> JobOutcome:
    """Do one journaled job exactly once: claim it, write and record the copy, mark it.

    A job already done is a no-op; one another live worker holds comes back ``busy``. A failure
    of the input (corrupt, unsupported, unknown owner, too small) marks the job failed with the
    reason and comes back ``permanent``; a registry failure leaves the input's fate to a retry.
    """
    from meshmark.pipeline.ingest import ingest_file

    worker = worker or worker_name()
    started = time.monotonic()
    if not claim_job(repo, job_id, worker):
        job = repo.get_job(job_id)
        state = job.state if job.state in (JOB_DONE, JOB_FAILED) else OUTCOME_BUSY
        return JobOutcome(
            job_id, state, job.owner_id, job.input_path, job.output_path, error=job.error,
            permanent=state == JOB_FAILED, noop=True, worker=worker,
        )
    job = repo.get_job(job_id)
    base = {"owner_id": job.owner_id, "input_path": job.input_path,
            "output_path": job.output_path, "worker": worker}
    try:
        with _Heartbeat(repo, job_id, worker):
            if sha256_file(job.input_path) != job.input_sha256:
                raise MeshmarkError("input changed after it was queued", job.input_path)
            sweep_temp_outputs(Path(job.output_path))
            [issue] = ingest_file(
                job.input_path, [job.owner_id], job.output_path, settings=settings, repo=repo
            )
            asset = repo.get_asset(issue.asset_id)
        repo.mark_job_done(job_id)
    except RegistryError as exc:
        _try_mark_failed(repo, job_id, str(exc))
        return JobOutcome(job_id, JOB_FAILED, **base, error=str(exc), permanent=False,
                          seconds=time.monotonic() - started)
    except Exception as exc:  # the input's fault: quarantine it, keep going with the next
        reason = str(exc) if isinstance(exc, MeshmarkError) else (
            f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}")
        _try_mark_failed(repo, job_id, reason)
        return JobOutcome(job_id, JOB_FAILED, **base, error=reason, permanent=True,
                          seconds=time.monotonic() - started)
    return JobOutcome(
        job_id, JOB_DONE, **base, asset_id=issue.asset_id, n_vertices=asset.n_vertices,
        seconds=time.monotonic() - started,
    )


def _try_mark_failed(repo: Repository, job_id: int, reason: str) -> None:
    # Unrecorded, the job stays running; its lease expires and a later claim retries it.
    with contextlib.suppress(RegistryError):
        repo.mark_job_failed(job_id, reason)


# ------------------------------------------------------------------------------ executors

_process_repos: dict[str, Repository] = {}


def run_job_in_process(job_id: int, settings: Settings) -> JobOutcome:
    """:func:`run_job` in a pool process, with that process's registry opened once."""
    from meshmark.pipeline.registry import open_repository

    repo = _process_repos.get(settings.db_url)
    if repo is None:
        repo = _process_repos[settings.db_url] = open_repository(settings)
    return run_job(job_id, settings=settings, repo=repo)


class Journal:
    """The journal as executors read it back (a :class:`~.executors.base.JournalView`)."""

    def __init__(self, repo: Repository, lease: float = LEASE_SECONDS) -> None:
        self.repo = repo
        self.lease = lease

    def outcome(self, job_id: int) -> JobOutcome | None:
        """A finished job's outcome; the asset comes from its issue record."""
        job = self.repo.get_job(job_id)
        if job.state not in (JOB_DONE, JOB_FAILED):
            return None
        asset_id, n_vertices = None, 0
        if job.state == JOB_DONE and Path(job.output_path).is_file():
            issue = self.repo.find_issue_by_output_hash(sha256_file(job.output_path))
            if issue is not None:
                asset_id = issue.asset_id
                n_vertices = self.repo.get_asset(issue.asset_id).n_vertices
        seconds = max((job.updated_at - job.created_at).total_seconds(), 0.0)
        return JobOutcome(
            job_id, job.state, job.owner_id, job.input_path, job.output_path, asset_id=asset_id,
            n_vertices=n_vertices, error=job.error, permanent=job.state == JOB_FAILED,
            seconds=seconds, worker=job.worker,
        )

    def abandoned(self, job_id: int) -> bool:
        """Running, but its holder's heartbeat is older than the lease."""
        job = self.repo.get_job(job_id)
        silent = (utcnow() - job.updated_at).total_seconds()
        return job.state == JOB_RUNNING and silent > self.lease


def abandoned_outcome(job_id: int, exc: BaseException) -> JobOutcome:
    """The outcome of a job whose pool process died under it (the job is released after)."""
    return JobOutcome(job_id, OUTCOME_ABANDONED, error=f"worker process died: {exc}")


def open_executor(settings: Settings, repo: Repository, workers: int | None = None) -> Any:
    """The executor the settings choose: ``inprocess`` (default) or ``celery``."""
    if settings.executor == "celery":
        from meshmark.plugins.executors.celery_app import CeleryExecutor

        return CeleryExecutor(Journal(repo), broker_url=settings.broker_url)
    from meshmark.plugins.executors.inprocess import InProcessExecutor

    return InProcessExecutor(
        run_job_in_process, settings, workers=workers or settings.workers,
        on_error=abandoned_outcome,
    )
