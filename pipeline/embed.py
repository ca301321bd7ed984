"""The embed use case: one source file in, one marked copy per owner out, every copy recorded.

    results = embed_file("chair.glb", ["alice", "bob"], "out/", settings=settings, repo=repo)

(The Celery task running it keeps its historical name, ``meshmark.ingest_file``.)

Steps: check the owners and the output paths (before anything is read or written), read the file
with its format plugin, weld and clean it into the analysis mesh, analyse it once, register the
asset if it is new (the same source file and profile reuse the asset and its key), then per owner:
the owner's codeword, embed, carry the displacement back onto every original vertex, write the
copy atomically, hash it, record the issue. Every owner's copy is computed before the first one
is written, so an embedding failure leaves nothing behind.

:func:`embed_copies` is the same work for the journal's jobs of one input (their owners and
output paths, as a worker runs them): one read and one analysis, each owner's own failure
returned instead of raised.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from meshmark.core import api
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.profile import Analysis
from meshmark.core.signature import shape_signature
from meshmark.db.errors import RegistryError
from meshmark.db.models import OWNER_ACTIVE, Asset
from meshmark.db.owner_ids import owner_id_problem
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings, check_n_bits, check_snr_db, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.errors import EmbedError, OutputError
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.inbox import sweep_temp_outputs
from meshmark.pipeline.registered import reference_blobs
from meshmark.pipeline.version import meshmark_version
from meshmark.plugins.cleaning import AnalysisMesh, apply_displacement, weld_and_clean
from meshmark.plugins.formats import format_for, read_mesh, write_obj_mesh, write_ply_mesh
from meshmark.plugins.formats.base import MeshDocument, before_publish
from meshmark.plugins.formats.safety import read_limits, side_policy

log = logging.getLogger(__name__)
_T = TypeVar("_T")


CLEAN_WRITERS = {".ply": write_ply_mesh, ".obj": write_obj_mesh}


@dataclass(frozen=True)
class IssueResult:
    """One delivered copy, as ``meshmark embed --json`` prints it."""

    asset_id: str
    owner_id: str
    output: Path
    bits: int
    snr_db: float
    strength: float
    profile: str
    output_sha256: str
    source_sha256: str
    new_asset: bool

    def to_dict(self) -> dict[str, Any]:
        """The public contract's fields first, then the extras."""
        return {
            "asset_id": self.asset_id,
            "owner_id": self.owner_id,
            "output": str(self.output),
            "bits": self.bits,
            "snr_db": round(self.snr_db, 3),
            "strength": self.strength,
            "profile": self.profile,
            "output_sha256": self.output_sha256,
            "source_sha256": self.source_sha256,
            "new_asset": self.new_asset,
        }


def output_paths(
    input_path: Path, owner_ids: list[str], out: Path, folder: bool = False
) -> dict[str, Path]:
    """Where each owner's copy goes.

    One owner: ``out`` is the file, unless it is an existing folder or ``folder`` (the user
    wrote it with a trailing slash, ``--out delivered/``: a folder, made if missing). Several
    owners, or one owner and a folder: ``out`` is a folder holding ``<owner-id>/<input name>``
    (the same layout whatever the number of owners). The output keeps the input's format, so a
    file ``out`` must have a suffix of the same format.
    """
    input_path, out = Path(input_path), Path(out)
    if len(owner_ids) == 1 and not out.is_dir() and not folder:
        paths = {owner_ids[0]: out}
        source_format = format_for(input_path)  # the input named first
        if not out.suffix:
            raise EmbedError(
                f"output for one owner is a file ending in {input_path.suffix}, or a folder: "
                "write it with a trailing '/' (or create it first)",
                str(out),
            )
        if source_format.name != format_for(out).name:
            raise EmbedError(
                f"output must keep the input's format ({input_path.suffix}), got {out.suffix!r}",
                str(out),
            )
    else:
        if out.exists() and not out.is_dir():
            raise EmbedError("output for several owners must be a folder", str(out))
        paths = {owner: out / owner / input_path.name for owner in owner_ids}
        for owner, path in paths.items():  # an owner id is one plain folder name
            if path.parent.parent != out or path.parent.name != owner:
                raise EmbedError(f"owner id {ascii(owner)} is not a folder name", str(out))
    source = input_path.resolve()
    for path in paths.values():
        if path.resolve() == source:
            raise EmbedError("output would overwrite the input", str(path))
    return paths


def _names_folder(out: str | Path) -> bool:
    """Whether ``out`` as the user wrote it ends with a path separator (``delivered/``): a
    folder, even one that does not exist yet (a Path has lost the slash: False)."""
    return isinstance(out, str) and out.endswith(("/", os.sep))


def check_owners(repo: Repository, owner_ids: list[str]) -> list[str]:
    """Distinct owner ids, in order; every one must exist and be active."""
    if not owner_ids:
        raise EmbedError("no owner given")
    unique = list(dict.fromkeys(owner_ids))
    for owner_id in unique:  # every id is a folder name: check them all before any lookup
        problem = owner_id_problem(owner_id)
        if problem is not None:
            raise EmbedError(f"invalid owner id {ascii(owner_id)[:80]}: {problem}")
    for owner_id in unique:
        _check_owner(repo, owner_id)
    return unique


def _check_owner(repo: Repository, owner_id: str) -> None:
    """An owner that may receive a copy: a valid id, registered and active."""
    problem = owner_id_problem(owner_id)
    if problem is not None:
        raise EmbedError(f"invalid owner id {ascii(owner_id)[:80]}: {problem}")
    try:
        owner = repo.get_owner(owner_id)
    except RegistryError:
        raise EmbedError(f"unknown owner {owner_id!r}: add it with `meshmark owners add`") from None
    if owner.status != OWNER_ACTIVE:
        raise EmbedError(f"owner {owner_id!r} is disabled")


def load_asset_key(repo: Repository, asset_id: str) -> AssetKey:
    """Decrypt an asset's key (the result holds the secret: never log or print it)."""
    return AssetKey.from_bytes(repo.load_key(asset_id))


def _resolve_asset(
    repo: Repository,
    *,
    asset_id: str | None,
    source_sha256: str,
    profile: str,
    n_bits: int | None,
) -> tuple[Asset | None, AssetKey | None]:
    """The registered asset to reuse (``--asset`` or the same source file), with its key."""
    asset: Asset | None
    if asset_id is not None:
        asset = repo.get_asset(asset_id)
        if asset.source_sha256 != source_sha256:
            # A re-export of the same model is fine; the key's sync data were computed from the
            # original, so say so rather than refuse.
            log.warning("input differs from the file asset %s was registered from", asset_id)
    else:
        asset = repo.find_asset_by_hash(source_sha256, profile)
        if asset is None:
            return None, None
    if n_bits is not None and n_bits != asset.n_bits:
        raise EmbedError(f"asset {asset.id} carries {asset.n_bits} bits, not {n_bits}")
    return asset, load_asset_key(repo, asset.id)


def embed_file(
    path: str | Path,
    owner_ids: list[str],
    out: str | Path,
    *,
    asset_id: str | None = None,
    n_bits: int | None = None,
    target_snr_db: float | None = None,
    clean_output: bool = False,
    settings: Settings | None = None,
    repo: Repository | None = None,
) -> list[IssueResult]:
    """Write and record one marked copy of ``path`` per owner; see the module docstring.

    ``n_bits`` (default ``settings.n_bits``) only matters for a new asset; an existing asset keeps
    its own and a different explicit value is refused. ``target_snr_db`` defaults to the settings.
    ``clean_output`` delivers the welded, cleaned analysis mesh (positions and triangles only, PLY
    or OBJ) instead of the input file with moved positions, for stores that want it.
    Raises :class:`EmbedError` (bad request), a format error (unreadable input) or a
    RegistryError; in each case no file is written.
    """
    settings = settings or load_settings()
    if target_snr_db is not None:
        check_snr_db(target_snr_db)
    if n_bits is not None:
        check_n_bits(n_bits)
    snr = settings.target_snr_db if target_snr_db is None else target_snr_db
    owns_repo = repo is None
    repo = repo or open_repository(settings)
    try:
        with _embedding(Path(path), Path(out), settings):
            if clean_output and Path(path).suffix.lower() not in CLEAN_WRITERS:
                raise EmbedError(
                    f"--clean-output writes PLY or OBJ, not "
                    f"{Path(path).suffix or 'files without a suffix'}"
                )
            owners = check_owners(repo, list(owner_ids))
            targets = output_paths(Path(path), owners, Path(out), folder=_names_folder(out))
            source = _prepare(
                Path(path), sha256_file(path), asset_id=asset_id, n_bits=n_bits,
                target_snr_db=snr, clean_output=clean_output, settings=settings, repo=repo,
            )
            # Every copy first, then every write: a failure in embedding leaves no partial
            # delivery.
            marked = {owner_id: _mark(source, owner_id) for owner_id in owners}
            return [_deliver(source, marked[o], targets[o], repo) for o in owners]
    finally:
        if owns_repo:
            repo.close()


def embed_copies(
    path: str | Path,
    targets: Mapping[str, str | Path],
    *,
    source_sha256: str | None = None,
    shared: SharedSource | None = None,
    settings: Settings,
    repo: Repository,
) -> dict[str, IssueResult | MeshmarkError]:
    """One marked copy of ``path`` per owner at the given output paths, from one read.

    The journal's fan-out (one input, several (owner, output) jobs): the file is read, cleaned,
    analysed and hashed once (``source_sha256``, if the caller has just checked it, is not
    computed again), then each owner's copy is marked, written and recorded as
    :func:`embed_file` does. An owner's own failure (unknown or disabled owner, an output that
    cannot be written, a registry failure while recording it) comes back as that owner's entry,
    the others are still delivered; a failure of the input itself (unreadable, unsupported, too
    small) raises, and then nothing is written. ``shared`` carries the analysis over to the next
    call for another file with the same bytes (see :class:`SharedSource`).
    """
    path = Path(path)
    results: dict[str, IssueResult | MeshmarkError] = {}
    with _embedding(path, path, settings):
        wanted: dict[str, Path] = {}
        for owner_id, target in targets.items():
            try:
                _check_owner(repo, owner_id)
                wanted[owner_id] = _checked_target(path, Path(target))
            except MeshmarkError as exc:
                results[owner_id] = exc
        if wanted:
            source = _prepare(
                path, source_sha256 or sha256_file(path), asset_id=None, n_bits=None,
                target_snr_db=settings.target_snr_db, clean_output=False, settings=settings,
                repo=repo, shared=shared,
            )
            marked = {owner_id: _mark(source, owner_id) for owner_id in wanted}
            for owner_id, target in wanted.items():
                try:
                    with _embedding(path, target, settings):
                        results[owner_id] = _deliver(source, marked[owner_id], target, repo)
                except MeshmarkError as exc:
                    results[owner_id] = exc
    return {owner_id: results[owner_id] for owner_id in targets}


@contextmanager
def _embedding(path: Path, out: Path, settings: Settings) -> Iterator[None]:
    """The read limits and side-file policy of an embedding, and its errors made one line."""
    try:
        with side_policy(asset_roots=settings.asset_roots, protected=(settings.home,)), \
                read_limits(max_vertices=settings.max_vertices, max_faces=settings.max_faces):
            yield
    except MeshmarkError as err:  # name the file, whichever layer refused it
        if err.path is None:
            err.with_path(str(path))
        raise
    except OSError as exc:  # reading was checked already: this is the output side
        where = exc.filename if exc.filename is not None else out
        raise OutputError(
            f"cannot write the output: {exc.strerror or type(exc).__name__}", str(where)
        ) from exc
    except (ArithmeticError, ValueError, IndexError, TypeError, MemoryError,
            RecursionError) as exc:  # a hostile mesh's arithmetic corner: still one line
        reason = " ".join(str(exc).split())
        raise MeshmarkError(
            f"internal error: {type(exc).__name__}{': ' + reason if reason else ''}",
            str(path),
        ) from exc


def _checked_target(input_path: Path, target: Path) -> Path:
    """A journaled output path: the input's format, and not the input itself."""
    if format_for(input_path).name != format_for(target).name:
        raise EmbedError(
            f"output must keep the input's format ({input_path.suffix}), got {target.suffix!r}",
            str(target),
        )
    if target.resolve() == input_path.resolve():
        raise EmbedError("output would overwrite the input", str(target))
    return target


@dataclass(frozen=True, eq=False)
class _Source:
    """One input read, cleaned and analysed once, with the asset and key all its copies share."""

    path: Path
    source_sha256: str
    document: MeshDocument
    analysis_mesh: AnalysisMesh
    analysis: Analysis
    asset: Asset
    key: AssetKey
    new_asset: bool
    target_snr_db: float
    clean_output: bool
    match_threshold: float = 1e-6


class SharedSource:
    """One analysis for files with the same bytes across :func:`embed_copies` calls.

    The daemon's fan-out: one model dropped into several owners' folders is several files. Each
    is still read (its own side files go with its own copies), but when the bytes and the
    geometry read are identical, the cleaning, analysis, asset and key of the first are reused.
    Lives for one group of jobs, never longer (the registry may change in between).
    """

    def __init__(self) -> None:
        self._source: _Source | None = None

    def like(self, path: Path, document: MeshDocument, source_sha256: str) -> _Source | None:
        """The kept source, for this file, if it has the same bytes and geometry."""
        kept = self._source
        if kept is None or kept.source_sha256 != source_sha256:
            return None
        if not (np.array_equal(kept.document.positions, document.positions)
                and np.array_equal(kept.document.faces, document.faces)):
            return None
        return replace(kept, path=path, document=document, new_asset=False)

    def keep(self, source: _Source) -> None:
        """Remember ``source`` for the next file."""
        self._source = source


@dataclass(frozen=True, eq=False)
class _Marked:
    """One owner's marked copy, computed and not yet written."""

    owner_id: str
    codeword: np.ndarray
    positions: np.ndarray
    result: api.EmbedResult


def _prepare(
    path: Path,
    source_sha256: str,
    *,
    asset_id: str | None,
    n_bits: int | None,
    target_snr_db: float,
    clean_output: bool,
    settings: Settings,
    repo: Repository,
    shared: SharedSource | None = None,
) -> _Source:
    """Read, weld and clean, analyse; the asset to reuse, or a new one registered."""
    document = read_mesh(path)
    if shared is not None:
        known = shared.like(path, document, source_sha256)
        if known is not None:
            return known
    analysis_mesh = weld_and_clean(document.positions, document.faces)
    asset, key = _resolve_asset(
        repo,
        asset_id=asset_id,
        source_sha256=source_sha256,
        profile=settings.profile,
        n_bits=n_bits,
    )
    profile = key.profile if key is not None else settings.profile
    analysis = api.analyze(analysis_mesh.mesh, profile=profile)
    new_asset = asset is None
    if asset is None:
        asset, key = _register(
            repo,
            path,
            source_sha256,
            analysis_mesh.mesh,
            analysis,
            profile,
            n_bits or settings.n_bits,
            target_snr_db,
            settings.modulation,
        )
    assert key is not None
    source = _Source(path, source_sha256, document, analysis_mesh, analysis, asset, key,
                     new_asset, target_snr_db, clean_output, settings.match_threshold)
    if shared is not None:
        shared.keep(source)
    return source


def _mark(source: _Source, owner_id: str) -> _Marked:
    """The owner's codeword, embedded, carried back onto every original vertex."""
    key = source.key
    codeword = owner_codeword(key.secret, owner_id, key.n_bits)
    result = api.embed(source.analysis, key, codeword, target_snr_db=source.target_snr_db)
    positions = apply_displacement(source.document.positions, source.analysis_mesh,
                                   result.vertices)
    _check_reads_back(source, owner_id, codeword, result.vertices)
    return _Marked(owner_id, codeword, positions, result)


def _check_reads_back(
    source: _Source, owner_id: str, codeword: np.ndarray, marked: np.ndarray
) -> None:
    """A file that is not the one its asset (``--asset``) was registered from: its copy must read
    back as the owner's, or it is refused. The key's lattice and pose were fitted to the
    original; on another model the copy carried no readable mark while the registry recorded it
    as issued, so its leak could never be traced. The ``paper`` profile does not read its own
    bits reliably (bench/paper/PAPER_PROFILE.md), so it is not checked."""
    if source.asset.source_sha256 == source.source_sha256 or source.key.profile == "paper":
        return
    from meshmark.core.mesh import Mesh

    mesh = Mesh(np.asarray(marked, dtype=np.float64), source.analysis_mesh.mesh.faces)
    analysis = api.analyze(mesh, profile=source.key.profile)
    score = api.detect(analysis, source.key, {owner_id: codeword})[owner_id]
    if not score.false_alarm_probability <= source.match_threshold:
        raise EmbedError(
            f"this file is not the model asset {source.asset.id} was registered from: its marked "
            f"copy does not read back ({score.bits_agree}/{score.bits_total} bits, false-alarm "
            f"probability {score.false_alarm_probability:.2g}); embed it as a new asset",
            str(source.path),
        )


def _deliver(source: _Source, marked: _Marked, target: Path, repo: Repository) -> IssueResult:
    """Write one owner's copy atomically, recorded before it appears under its name."""
    owner_id, codeword, result = marked.owner_id, marked.codeword, marked.result
    asset, key = source.asset, source.key
    sweep_temp_outputs(target)  # what a killed run left beside it
    recorded: list[str] = []

    def record(final: Path, temporary: Path) -> None:
        # Issue 12 #7: the copy is recorded while it is still a temporary file, so every
        # file a customer can find under its final name is attributable, even after kill -9.
        if os.path.abspath(final) != os.path.abspath(target):
            return  # a side file (material, buffer): not the marked copy itself
        digest = sha256_file(temporary)
        repo.record_issue(
            asset_id=asset.id,
            owner_id=owner_id,
            payload_hex=np.packbits(codeword.astype(np.uint8), bitorder="little")
            .tobytes().hex(),
            output_sha256=digest,
            output_path=str(target),
            params={
                "profile": key.profile,
                "n_bits": key.n_bits,
                "target_snr_db": source.target_snr_db,
                "snr_db": float(result.snr_db),
                "strength": float(result.strength),
                "source_sha256": source.source_sha256,
                "meshmark_version": meshmark_version(),
            },
        )
        recorded.append(digest)

    with before_publish(record):
        if source.clean_output:
            CLEAN_WRITERS[source.path.suffix.lower()](
                target, result.vertices, source.analysis_mesh.mesh.faces
            )
        else:
            source.document.write(target, marked.positions)
    if not recorded:  # a third-party writer that bypasses atomic_write: record it now
        record(target, target)
    log.info("issued %s of asset %s to %s (%.1f dB)", target, asset.id, owner_id, result.snr_db)
    return IssueResult(
        asset_id=asset.id,
        owner_id=owner_id,
        output=target,
        bits=key.n_bits,
        snr_db=float(result.snr_db),
        strength=float(result.strength),
        profile=key.profile,
        output_sha256=recorded[-1],
        source_sha256=source.source_sha256,
        new_asset=source.new_asset,
    )


def _register(
    repo: Repository,
    path: Path,
    source_sha256: str,
    mesh: Any,
    analysis: Any,
    profile: str,
    n_bits: int,
    target_snr_db: float,
    modulation: str | None = None,
) -> tuple[Asset, AssetKey]:
    """Register a new asset with a fresh key, its strength calibrated for ``target_snr_db`` (every
    later copy of the asset is marked at that strength or weaker); a concurrent registration of
    the same file wins. The registration reference is built beside the key (see
    :func:`_beside`). ``modulation``: the robust profile's (settings.modulation), None for the
    profile's default."""
    reference_later = _beside(reference_for, mesh, path)
    params = {"modulation": modulation} if modulation and profile == "robust" else None
    try:
        key = api.create_key(analysis, n_bits=n_bits, target_snr_db=target_snr_db, params=params)
    except BaseException:
        with suppress(Exception):  # waited for; the key's error is the one to report
            reference_later()
        raise
    reference = reference_later()
    try:
        asset = repo.add_asset(
            source_sha256=source_sha256,
            name=path.name,
            n_vertices=mesh.n_vertices,
            n_faces=mesh.n_faces,
            signature=shape_signature(mesh),
            profile=key.profile,
            n_bits=key.n_bits,
            key_blob=key.to_bytes(),
            source_path=str(path.absolute()),
            reference=reference,
        )
    except RegistryError:
        existing = repo.find_asset_by_hash(source_sha256, key.profile)
        if existing is None:
            raise
        return existing, load_asset_key(repo, existing.id)
    return asset, key


def _beside(fn: Callable[..., _T], *args: Any) -> Callable[[], _T]:
    """``fn(*args)`` started on a second thread when this process may use two cores, and what
    waits for its result (or its error); run when asked on one core. The key and the reference
    read the same analysis mesh and share no state but the compiled loops' caches: each gets
    the same bytes as alone (tests/test_embed_overlap.py), and their compiled loops and numpy's
    large passes release the GIL, so a second core takes the reference's wall time off the
    command's (bench/speed/WHOLEPROC.md)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    if cores < 2:
        return lambda: fn(*args)
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="meshmark-beside")
    future = pool.submit(fn, *args)
    pool.shutdown(wait=False)
    return future.result


def reference_for(mesh: Any, path: Path) -> tuple[bytes, bytes] | None:
    """The new asset's registration reference (sealed with its key), or None, logged, for an
    original it cannot be made of: the asset is still registered and marked; scans then read
    its copies blind only, as before references existed."""
    try:
        return reference_blobs(mesh)
    except MeshmarkError as exc:
        log.warning("no registration reference for %s: %s", path, exc)
        return None
