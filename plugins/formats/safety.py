"""The checks every format plugin shares when it touches a file other than its own input.

Side files (an OBJ's ``mtllib`` and texture maps, a glTF's external buffers and images) are named
by the input, so a hostile input names whatever it likes: ``/home/me/.meshmark/master.key``, a
symlink to it, ``../../elsewhere``, a FIFO. The rules, in one place:

* **Sources** (:func:`side_file_source`): a side file is taken only if it resolves (symlinks
  followed) to a **regular file** inside the input's own folder tree or under one of the
  :attr:`SidePolicy.asset_roots` an admin configured, and never inside a protected folder
  (the meshmark home). Anything else is an :class:`UnsafeFileError` naming the side file, so
  ``embed`` fails before writing and the daemon quarantines the input. A side file that does not
  exist is skipped, as before.
* **Reading** (:func:`read_regular`): opened without blocking and without following a final
  symlink, checked to be a regular file on the open descriptor, so a FIFO or a device swapped in
  after the check cannot hang the reader.

The policy in force is a context variable: the pipeline sets it from its settings around a read
and a write (:func:`side_policy`); without it the default home (``$MESHMARK_HOME`` or
``~/.meshmark``) is protected and there are no extra asset roots.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path

from meshmark.plugins.formats.errors import CorruptFileError, UnsafeFileError

_CHUNK = 1 << 20


@dataclass(frozen=True)
class SidePolicy:
    """Where side files may come from (besides the input's own folder) and what is off limits."""

    asset_roots: tuple[Path, ...] = ()
    protected: tuple[Path, ...] = ()


def _default_policy() -> SidePolicy:
    homes = {Path(os.path.expanduser("~/.meshmark"))}
    if os.environ.get("MESHMARK_HOME"):
        homes.add(Path(os.path.expanduser(os.environ["MESHMARK_HOME"])))
    return SidePolicy(protected=tuple(sorted(homes)))


_POLICY: ContextVar[SidePolicy | None] = ContextVar("meshmark_side_policy", default=None)


def current_policy() -> SidePolicy:
    """The policy set by :func:`side_policy`, or the default one."""
    return _POLICY.get() or _default_policy()


@contextmanager
def side_policy(
    *, asset_roots: Iterable[Path] = (), protected: Iterable[Path] = ()
) -> Iterator[SidePolicy]:
    """Use this policy for side files read or copied inside the ``with`` block."""
    policy = SidePolicy(tuple(Path(p) for p in asset_roots), tuple(Path(p) for p in protected))
    token = _POLICY.set(policy)
    try:
        yield policy
    finally:
        _POLICY.reset(token)


def _within(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def _real(path: Path) -> Path:
    return Path(os.path.realpath(path))


def side_file_source(base_dir: Path, name: str) -> Path | None:
    """The real path of side file ``name`` (relative to ``base_dir``), or None if it is absent.

    Raises :class:`UnsafeFileError` when it exists but is not a regular file inside the input's
    folder tree (or an asset root), or lies inside a protected folder.
    """
    if "\x00" in name:
        raise UnsafeFileError(f"side file name {name!r} contains a NUL byte")
    base = Path(os.path.abspath(base_dir))
    candidate = Path(os.path.normpath(base / name))
    if not os.path.lexists(candidate):
        return None
    real = _real(candidate)
    policy = current_policy()
    for protected in policy.protected:
        if _within(real, _real(protected)):
            raise UnsafeFileError(f"side file {name!r} lies inside the meshmark home")
    roots = [_real(base), *(_real(root) for root in policy.asset_roots)]
    if not any(_within(real, root) for root in roots):
        how = "a symlink leading" if os.path.islink(candidate) or real != candidate else "a path"
        raise UnsafeFileError(f"side file {name!r} is {how} outside the input's folder")
    try:
        info = os.stat(real)
    except OSError as exc:
        raise UnsafeFileError(f"side file {name!r} cannot be read: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise UnsafeFileError(f"side file {name!r} is not a regular file")
    return real


def side_file_target(out_dir: Path, name: str) -> Path:
    """Where side file ``name`` goes beside an output in ``out_dir``: inside it, or refused.

    The name is normalised first (``a/../b`` is ``b``); one that climbs out of ``out_dir``, or a
    folder on the way that is a symlink leading out, is an :class:`UnsafeFileError`.
    """
    out = Path(os.path.abspath(out_dir))
    target = Path(os.path.normpath(out / name))
    if not _within(target, out) or target == out:
        raise UnsafeFileError(f"side file {name!r} would be written outside the output folder")
    probe = target.parent
    while not os.path.lexists(probe) and probe != out:
        probe = probe.parent
    if not _within(_real(probe), _real(out)):
        raise UnsafeFileError(f"side file {name!r} would be written through a symlink leading "
                              "outside the output folder")
    return target


def not_regular_reason(mode: int) -> str:
    """Why a path of this ``st_mode`` is refused as a model: what it is instead."""
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    return "not a regular file (a FIFO, device or socket)"


def read_regular(path: Path, what: str = "file") -> bytes:
    """The bytes of a regular file; a FIFO, device or socket is refused without blocking."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags | getattr(os, "O_NOFOLLOW", 0))
    except OSError as exc:
        raise UnsafeFileError(f"{what} cannot be opened: {exc.strerror}", str(path)) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UnsafeFileError(f"{what} is not a regular file", str(path))
        chunks = []
        while chunk := os.read(fd, _CHUNK):
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


# --- size ceilings ---------------------------------------------------------------------------

DEFAULT_MAX_VERTICES = 20_000_000
DEFAULT_MAX_FACES = 20_000_000


@dataclass(frozen=True)
class ReadLimits:
    """The largest mesh a reader accepts (far above real assets; an admin may lower it)."""

    max_vertices: int = DEFAULT_MAX_VERTICES
    max_faces: int = DEFAULT_MAX_FACES


_LIMITS: ContextVar[ReadLimits | None] = ContextVar("meshmark_read_limits", default=None)


def current_limits() -> ReadLimits:
    """The ceilings in force (see :func:`read_limits`)."""
    return _LIMITS.get() or ReadLimits()


@contextmanager
def read_limits(
    *, max_vertices: int | None = None, max_faces: int | None = None
) -> Iterator[ReadLimits]:
    """Use these ceilings for every file read inside the ``with`` block."""
    base = current_limits()
    limits = ReadLimits(
        base.max_vertices if max_vertices is None else int(max_vertices),
        base.max_faces if max_faces is None else int(max_faces),
    )
    token = _LIMITS.set(limits)
    try:
        yield limits
    finally:
        _LIMITS.reset(token)


def check_counts(vertices: int, faces: int) -> None:
    """A CorruptFileError if a file declares (or holds) more than the ceilings allow."""
    limits = current_limits()
    if vertices > limits.max_vertices:
        raise CorruptFileError(
            f"{vertices} vertices is more than the limit of {limits.max_vertices} vertices"
        )
    if faces > limits.max_faces:
        raise CorruptFileError(f"{faces} faces is more than the limit of {limits.max_faces} faces")


_PLY_SIZES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2,
    "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4,
    "double": 8, "float64": 8,
}  # fmt: skip


def check_ply_header(raw: bytes) -> None:
    """Refuse a PLY whose header declares more rows than its body can hold, before parsing.

    A binary row takes at least the sum of its scalar sizes plus one count per list; an ASCII
    row at least two bytes (a value and a line end). So a lying header costs nothing.
    """
    end = raw.find(b"end_header")
    if end < 0:
        return  # the parser reports it
    body_start = raw.find(b"\n", end)
    body = len(raw) - (body_start + 1 if body_start >= 0 else len(raw))
    binary = b"format binary" in raw[:end]
    needed, counts = 0, {}
    element, count, row = None, 0, 0
    for line in raw[:end].splitlines() + [b"element __end__ 0"]:
        words = line.split()
        if len(words) >= 3 and words[0] == b"element":
            if element is not None:
                needed += count * (row if binary else 2)
                counts[element] = count
            try:
                element, count, row = words[1].decode("ascii", "replace"), int(words[2]), 0
            except ValueError:
                raise CorruptFileError(f"PLY element {words[1]!r} has a bad count") from None
            if count < 0:
                raise CorruptFileError(f"PLY element {element!r} declares a negative count")
        elif len(words) >= 3 and words[0] == b"property" and element is not None:
            kind = words[2] if words[1] == b"list" else words[1]
            row += _PLY_SIZES.get(kind.decode("ascii", "replace"), 1)
    check_counts(counts.get("vertex", 0), counts.get("face", 0))
    if needed > body:
        raise CorruptFileError(
            f"PLY header declares {needed} bytes of rows but the file holds {body}"
        )
