"""Evidence reports: ``meshmark scan FILE --report PATH.html`` and ``verify ... --report``.

One self-contained, signed HTML file per scanned file, for people without meshmark: the verdict in
a sentence, the figures, pictures (suspect beside the registered copy, where the mark was read,
the null distribution, the candidates), the chain of custody and how to check it all.

Modules: :mod:`.evidence` (the content, from the scan and the registry), :mod:`.render` (the
numpy/numba mesh rasteriser), :mod:`.plots` (matplotlib charts), :mod:`.html` (the page),
:mod:`.signing` (Ed25519 signatures, the key in the home). :func:`write_report` ties them
together and records the report's hash in the scan's audit entry.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from meshmark.core.errors import MeshmarkError
from meshmark.db.errors import RegistryError
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.scan import ScanContext, ScanResult

if TYPE_CHECKING:
    from meshmark.pipeline.report import signing

log = logging.getLogger(__name__)
MAX_REPORT_BYTES = 256 << 20  # far above any report meshmark writes (four pages, PNG pictures)


class ReportError(MeshmarkError):
    """The report could not be written (the scan itself stands, and is in the audit log)."""


@dataclass(frozen=True)
class ReportRecord:
    """A written report: ``path`` and the SHA-256 of its bytes (what the audit log records)."""

    path: Path
    sha256: str

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "sha256": self.sha256}


def check_writable(path: Path, what: str = "the report") -> None:
    """ReportError unless ``path`` can be created or replaced (its folder exists, is writable,
    and the path is not a folder). A missing folder is refused, not made: a mistyped folder
    would otherwise hide the file where the user will not look. ``what``: named in the error."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ReportError(f"cannot write {what}: it is a folder", str(path))
    if not folder.is_dir():
        raise ReportError(f"cannot write {what}: its folder does not exist", str(path))
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ReportError(f"cannot write {what}: permission denied", str(path))


def write_report(
    result: ScanResult,
    context: ScanContext,
    path: str | Path,
    *,
    mode: str,
    settings: Settings,
    repo: Repository,
) -> ReportRecord:
    """Write the signed report of ``result`` to ``path`` and record its hash in the scan's
    audit entry. ReportError (the audit entry records it) if it cannot be written."""
    from meshmark.pipeline.report import html, signing
    from meshmark.pipeline.report.evidence import gather
    from meshmark.plugins.formats.base import atomic_write_bytes

    path = Path(path)
    try:
        check_writable(path)
        key = signing.signing_key(settings.home)
        evidence = gather(
            result,
            context,
            mode=mode,
            settings=settings,
            repo=repo,
            report_path=path,
            signing_key_id=signing.key_id(key.public_key()),
        )
        document = signing.sign(html.page(evidence), key)
        try:
            atomic_write_bytes(path, document)
        except OSError as exc:
            raise ReportError(
                f"cannot write the report: {exc.strerror or exc}", str(path)
            ) from None
    except MeshmarkError as exc:
        _record(repo, result, {"path": str(path), "error": exc.reason})
        raise
    record = ReportRecord(path, hashlib.sha256(document).hexdigest())
    _record(repo, result, record.to_dict())
    log.info("wrote report %s (sha256 %s)", path, record.sha256)
    return record


def _record(repo: Repository, result: ScanResult, report: dict[str, Any]) -> None:
    if result.audit_id is None:
        return
    try:
        repo.record_report(result.audit_id, report)
    except RegistryError as exc:
        log.warning("could not record report %s in the audit log: %s", report["path"], exc)


def verify_report(
    path: str | Path, *, settings: Settings | None = None, public_key_file: Path | None = None
) -> signing.Checked:
    """:class:`signing.Checked` of the report at ``path``, against ``public_key_file`` or the
    home's signing key. MeshmarkError if the file or key cannot be read or it is not a signed
    report."""
    from meshmark.pipeline.files import read_small_regular_file
    from meshmark.pipeline.report import signing

    path = Path(path)
    document = read_small_regular_file(path, "report", MAX_REPORT_BYTES)
    if public_key_file is not None:
        key = signing.load_public_key(public_key_file)
    else:
        assert settings is not None
        home_key = Path(settings.home) / signing.KEY_FILE
        if not home_key.exists():
            raise MeshmarkError(
                f"no report signing key in {settings.home}: pass --public-key "
                "FILE (exported by `meshmark report public-key`)",
                str(path),
            )
        key = signing.public_key(settings.home)
    try:
        return signing.check(document, key)
    except signing.ReportSignatureError as exc:
        raise exc.with_path(str(path)) from None
