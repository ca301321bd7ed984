"""Where a dropped file's copies go: the INBOX/OUTBOX layout, its path checks, moving inputs.

``INBOX/<owner-id>/<relative path>`` becomes ``OUTBOX/<owner-id>/<relative path>``
(:func:`plan_inbox_file`); a batch folder with explicit owners gives
``OUTBOX/<owner-id>/<relative path>`` for every owner (:func:`plan_folder`). A path that leaves its
root through ``..`` or a symlink is an :class:`~meshmark.pipeline.errors.UnsafePathError`. Inputs
are never deleted: :func:`move_aside` archives, :func:`quarantine` sets a refused one aside with
its reason.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from meshmark.db.owner_ids import owner_id_problem
from meshmark.pipeline.errors import UnsafePathError

# Names a copier uses while a file is still arriving, or that are not models at all.
IGNORED_PREFIXES = (".", "~")
IGNORED_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", ".swp", ".reason.txt")
# Files a model names beside itself (OBJ materials and textures, glTF buffers and images): they
# travel with their model (its writer copies them), so they are not jobs of their own.
SIDE_FILE_SUFFIXES = (
    ".mtl", ".bin", ".png", ".jpg", ".jpeg", ".tga", ".bmp", ".gif", ".tif", ".tiff", ".dds",
    ".exr", ".hdr", ".webp", ".ktx", ".ktx2", ".basis",
)


@dataclass(frozen=True)
class JobPlan:
    """One unit of work before it is journaled: an input, an owner, where the copy goes."""

    input_path: Path
    owner_id: str
    output_path: Path
    relative_path: Path


def is_ignored(path: Path) -> bool:
    """Hidden, temporary and partial files: a copier is still at work, or they are not models."""
    name = path.name
    return name.startswith(IGNORED_PREFIXES) or name.lower().endswith(IGNORED_SUFFIXES)


def is_side_file(path: Path) -> bool:
    """A material, texture or buffer that a model dropped beside it names (not a model itself).

    Taken as a job, it would be refused as unsupported and moved to quarantine, and the model
    naming it would be delivered without it (or not at all: a glTF whose buffer was moved).
    """
    return path.suffix.lower() in SIDE_FILE_SUFFIXES


def relative_inside(root: Path, path: Path) -> Path:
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
    relative = relative_inside(inbox, path)
    if len(relative.parts) < 2:
        raise UnsafePathError("a file must be inside INBOX/<owner-id>/", str(path))
    owner_id, rest = relative.parts[0], Path(*relative.parts[1:])
    problem = owner_id_problem(owner_id)
    if problem is not None:
        raise UnsafePathError(f"invalid owner id {ascii(owner_id)[:80]}: {problem}", str(path))
    output = Path(os.path.abspath(outbox)) / owner_id / rest
    relative_inside(outbox, output)
    return JobPlan(Path(os.path.abspath(path)), owner_id, output, rest)


def plan_folder(
    folder: Path, outbox: Path, owner_ids: list[str] | None
) -> tuple[list[JobPlan], list[tuple[Path, str]]]:
    """Every job of a batch run, and the files (and symlinked folders) refused, with the reason.

    With owners: each model under ``folder`` goes to every owner at ``OUTBOX/<owner>/<rel>``.
    Without: ``folder`` has the INBOX layout, ``<owner>/<rel>``. Side files (:func:`is_side_file`)
    are neither: they go with the model that names them.
    """
    plans: list[JobPlan] = []
    refused: list[tuple[Path, str]] = []
    linked: list[Path] = []
    for path in walk_models(folder, linked):
        if is_side_file(path):
            continue
        try:
            if owner_ids:
                relative = relative_inside(folder, path)
                for owner_id in dict.fromkeys(owner_ids):
                    output = Path(os.path.abspath(outbox)) / owner_id / relative
                    relative_inside(outbox, output)
                    plans.append(JobPlan(Path(os.path.abspath(path)), owner_id, output, relative))
            else:
                plans.append(plan_inbox_file(folder, outbox, path))
        except UnsafePathError as exc:
            refused.append((path, exc.reason))
    refused += [(path, LINKED_FOLDER_REASON) for path in linked]
    return plans, refused


# Why a symlinked folder under an INBOX or batch folder is not read (logged, or refused by batch).
LINKED_FOLDER_REASON = (
    "a symlinked folder is not followed (it may lead out of the tree): its files are not "
    "taken; move or copy them in instead"
)


def walk_models(folder: Path, linked_folders: list[Path] | None = None) -> Iterator[Path]:
    """Candidate files under ``folder`` in a stable order, skipping hidden and temporary names.

    Symlinked files are yielded (not followed) so the caller refuses them by name. Symlinked
    folders are never entered; with ``linked_folders``, each one met is appended there, so the
    caller can say why its files are not taken.
    """
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not is_ignored(Path(d)))
        if linked_folders is not None:
            linked_folders += [Path(dirpath) / d for d in dirnames
                               if (Path(dirpath) / d).is_symlink()]  # fmt: skip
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
