"""The partial-match shortlist: which registered assets a part of, or a scene holding, a suspect
may come from, by votes of nearest keypoint descriptors.

Each asset contributes a compact set of its reference's keypoint descriptors (at most
``INDEX_DESCRIPTORS``, float16), sealed under the master key with its reference
(:mod:`meshmark.db.repository.references`): they are computed from the original, so nothing of
them is stored in clear. A suspect's descriptor votes for the assets of its nearest indexed
descriptors, shared among every asset about as near (:meth:`DescriptorIndex.votes`, a ratio test
that tolerates look-alike assets); the assets with the most votes, and at least ``MIN_VOTES``,
are shortlisted.

Search: below ``EXACT_BELOW`` indexed descriptors every one is compared (exact). Above, the index
is an inverted file: a coarse quantiser (k-means in numpy, about sqrt(n) lists, trained on a
seeded sample) assigns each descriptor to a list, and a suspect's descriptor is compared only
with the lists of its ``PROBES`` nearest centroids, so the cost grows about as sqrt(n), not n.
The lists are re-trained when the index has grown ``RETRAIN_GROWTH`` times since they were.

Where the index lives: in memory on the database object (like the signature shortlist's
matrix), and persisted in the registry (``descriptor_index`` table) as one blob sealed under the
master key, because it is derived from the sealed descriptor sets and would give away what
they hide if it were kept in clear (and a file beside the registry would be missed by a
shared, multi-host registry). A process loads it with one query and one decryption instead of
opening every asset's set (format 2: every array read in place with ``np.frombuffer``, the
descriptors uint8), and, unless the references' stamp (rows, newest stored at) is the one it was
stored with, brings it up to date from their (asset, stored at) listing: only rows stored since
are opened, rows deleted or replaced since are dropped, and the result is persisted again.
``refresh`` does that at ingest, so a scan after an ingest only reads. The persisted blob is a
cache: one that does not open or parse is refused (one logged line) and the index is rebuilt
from the references, which stay the truth.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numba
import numpy as np

from meshmark.db.errors import RegistryError
from meshmark.db.repository import Repository

log = logging.getLogger(__name__)

INDEX_DESCRIPTORS = 64  # per asset: what a registry of 10,000 assets keeps in memory
MIN_VOTES = 4  # fewer votes than this shortlists nobody
RATIO = 0.8  # Lowe's ratio test on descriptor distances
NEIGHBOURS = 16  # nearest indexed descriptors a suspect's descriptor looks at
EXACT_BELOW = 16_384  # indexed descriptors under which every one is compared
PROBES = 8  # coarse lists a suspect's descriptor is compared with
TRAIN_SAMPLE = 40_000  # descriptors the coarse quantiser is trained on (a seeded sample)
KMEANS_ROUNDS = 10
RETRAIN_GROWTH = 4.0  # re-train the lists once the index holds this many times their sample
_MAGIC = b"MMDX"
_HEADER = struct.Struct("<4sII")
QUANT = 255.0  # descriptors are held as uint8 ``round(QUANT * x)``: FPFH rows are unit-length
# and non-negative, so every element is in [0, 1] (see ``quantised``)
_INDEX_MAGIC = b"MMDI"
_INDEX_FORMAT = 2  # 1: float16 rows and a text listing (still read)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
_INDEX_HEADER = struct.Struct("<4sIIIQIIQ")  # magic, format, dim, lists, trained on,
# indexed assets, rows read without descriptors, descriptors
_STAMP = struct.Struct("<Qq")  # format 2: the references' stamp it was brought up to date with
# (rows, newest stored at in microseconds, -1: none); rows _NO_STAMP: never stamped
_NO_STAMP = 2**64 - 1


def index_blob(descriptors: np.ndarray, *, seed: int = 0) -> bytes:
    """The shortlist's share of a reference: at most ``INDEX_DESCRIPTORS`` of its descriptors
    (a seeded choice, so reindexing the same original gives the same bytes), float16."""
    d = np.asarray(descriptors, np.float32)
    if d.ndim != 2:
        raise ValueError("descriptors must be a (k, d) array")
    d = d[np.all(np.isfinite(d), axis=1)]
    if len(d) > INDEX_DESCRIPTORS:
        pick = np.random.default_rng(seed).choice(len(d), INDEX_DESCRIPTORS, replace=False)
        d = d[np.sort(pick)]
    return _HEADER.pack(_MAGIC, d.shape[0], d.shape[1]) + d.astype("<f2").tobytes()


def parse_index_blob(blob: bytes) -> np.ndarray:
    """(k, d) float32 descriptors of :func:`index_blob`; ValueError for anything else."""
    if len(blob) < _HEADER.size:
        raise ValueError("descriptor set too short")
    magic, k, d = _HEADER.unpack_from(blob)
    if magic != _MAGIC or len(blob) != _HEADER.size + 2 * k * d:
        raise ValueError("not a descriptor set")
    return np.frombuffer(blob, "<f2", offset=_HEADER.size).astype(np.float32).reshape(k, d)


def quantised(descriptors: np.ndarray) -> np.ndarray:
    """(k, d) uint8 ``round(QUANT * x)`` of descriptors in [0, 1] (clipped): what the index holds
    and persists, half of float16's bytes, so a fresh process decrypts and reads half as much
    (bench/scan/INDEX-RECALL.md measures the load and the recall against float32)."""
    x = np.clip(np.asarray(descriptors, np.float32), 0.0, 1.0) * np.float32(QUANT)
    return np.ascontiguousarray(np.rint(x), np.uint8)


def _sq_norms(x: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, x)


def nearest_centroid(x: np.ndarray, centroids: np.ndarray, chunk: int = 16384) -> np.ndarray:
    """(n,) int32: the nearest of ``centroids`` to each row of ``x``."""
    c_sq = _sq_norms(centroids)[None, :]
    out = np.empty(len(x), np.int32)
    for start in range(0, len(x), chunk):
        d = x[start : start + chunk] @ centroids.T
        d *= -2.0
        d += c_sq
        out[start : start + chunk] = d.argmin(axis=1)
    return out


def train_quantiser(x: np.ndarray, n_lists: int, *, seed: int = 0) -> np.ndarray:
    """(n_lists, d) k-means centroids of ``x`` (float32; ``KMEANS_ROUNDS`` Lloyd rounds from a
    seeded choice of rows; a list left empty is re-seeded with a random row)."""
    rng = np.random.default_rng(seed)
    centroids = x[rng.choice(len(x), n_lists, replace=False)].copy()
    for _ in range(KMEANS_ROUNDS):
        label = nearest_centroid(x, centroids)
        counts = np.bincount(label, minlength=n_lists)
        sums = np.stack([np.bincount(label, x[:, j], n_lists) for j in range(x.shape[1])], 1)
        full = counts > 0
        centroids[full] = sums[full] / counts[full, None]
        if not full.all():
            centroids[~full] = x[rng.choice(len(x), int((~full).sum()), replace=False)]
    return centroids


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_rows(
    q: np.ndarray, matrix: np.ndarray, ranges: np.ndarray, probe: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(squared distances, rows), (n, k) each, nearest first: the ``k`` nearest rows of
    ``matrix`` (uint8, quantised) to each query (float32, quantised units) among the row ranges
    ``ranges[l]:ranges[l + 1]`` of the lists ``l`` in its ``probe`` row (-1 / inf pad). Distances
    are summed differences, so identical rows tie exactly; ties keep the lower row. One fused
    pass, single-threaded (BLAS threads on small blocks cost more than they give on a shared
    machine)."""
    n, dim = q.shape
    best_d = np.full((n, k), np.inf, np.float32)
    best_r = np.full((n, k), -1, np.int64)
    for i in range(n):
        for p in range(probe.shape[1]):
            lst = probe[i, p]
            for row in range(ranges[lst], ranges[lst + 1]):
                worst = best_d[i, k - 1]
                s = np.float32(0.0)
                for j in range(dim):
                    t = q[i, j] - np.float32(matrix[row, j])
                    s += t * t
                    if s >= worst:
                        break
                if s < worst:
                    pos = k - 1
                    while pos > 0 and best_d[i, pos - 1] > s:
                        best_d[i, pos] = best_d[i, pos - 1]
                        best_r[i, pos] = best_r[i, pos - 1]
                        pos -= 1
                    best_d[i, pos] = s
                    best_r[i, pos] = row
    return best_d, best_r


@dataclass
class DescriptorIndex:
    """Every asset's indexed descriptors, which list of the coarse quantiser each is in (once it
    is trained), and the (asset, stored at) of every reference row it has read.

    Two forms of the same content: per asset (``_sets``, ``_lists``: what an update changes) and
    joined in search order (``_joined``: one matrix sorted by list, what a vote reads and what is
    persisted). A loaded index has only the joined form; the per-asset one is made from it the
    first time an update needs it, and the joined one again after a change."""

    dim: int | None = None
    seen: dict[str, datetime] = field(default_factory=dict)  # every row read, indexed or not
    centroids: np.ndarray | None = None
    trained_on: int = 0  # descriptors in the index when the lists were trained
    stored_format: int = _INDEX_FORMAT  # of the persisted blob it was read from (older: re-stored)
    stamp: tuple[int, Any] | None = None
    _sets: dict[str, np.ndarray] | None = field(default_factory=dict)  # asset -> (k, dim)
    _lists: dict[str, np.ndarray] = field(default_factory=dict)  # asset -> (k,) int32
    _joined: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None
    _joined_ids: list[str] = field(default_factory=list)

    @property
    def sets(self) -> dict[str, np.ndarray]:
        """asset id -> its (k, dim) uint8 quantised descriptors (:func:`quantised`)."""
        if self._sets is None:  # loaded: split the joined matrix by asset
            matrix, owner, offsets = self._joined  # type: ignore[misc]
            order = np.argsort(owner, kind="stable")
            counts = np.bincount(owner, minlength=len(self._joined_ids))
            label = (None if offsets is None
                     else np.repeat(np.arange(len(offsets) - 1, dtype=np.int32), np.diff(offsets)))
            bounds = np.concatenate([[0], np.cumsum(counts)])
            sets, lists = {}, {}
            for i, a in enumerate(self._joined_ids):
                rows = order[bounds[i] : bounds[i + 1]]
                sets[a] = matrix[rows]
                if label is not None:
                    lists[a] = label[rows]
            self._sets, self._lists = sets, lists
        return self._sets

    @property
    def ids(self) -> list[str]:
        """The indexed assets."""
        return self._joined_ids if self._sets is None else list(self._sets)

    @property
    def size(self) -> int:
        """How many descriptors are indexed."""
        if self._sets is None:
            return len(self._joined[0])  # type: ignore[index]
        return sum(len(d) for d in self._sets.values())

    def add(self, asset_id: str, descriptors: np.ndarray) -> None:
        """Index one asset's descriptors (replacing any it had; a set of another length than the
        index's is skipped: it was made by another descriptor)."""
        self.remove(asset_id)
        if len(descriptors) == 0:
            return
        if self.dim is None:
            self.dim = descriptors.shape[1]
        if descriptors.shape[1] != self.dim:
            log.warning("skipped the descriptors of asset %s: length %d, the index's is %d",
                        asset_id, descriptors.shape[1], self.dim)
            return
        d = quantised(descriptors)
        self.sets[asset_id] = d
        if self.centroids is not None:
            self._lists[asset_id] = nearest_centroid(d.astype(np.float32), self.centroids)
        self._joined = None

    def remove(self, asset_id: str) -> None:
        """Drop an asset's descriptors (nothing if it has none)."""
        if self.sets.pop(asset_id, None) is not None:
            self._lists.pop(asset_id, None)
            self._joined = None

    def train(self, *, seed: int = 0) -> None:
        """(Re-)train the coarse quantiser when the index is large enough to need one and it has
        none, or has grown ``RETRAIN_GROWTH`` times since (see the module docstring)."""
        n = self.size
        if n < EXACT_BELOW:
            return
        if self.centroids is not None and n < RETRAIN_GROWTH * self.trained_on:
            return
        sets = self.sets
        matrix = np.concatenate(list(sets.values()))
        sample = matrix
        if n > TRAIN_SAMPLE:
            sample = matrix[np.random.default_rng(seed).choice(n, TRAIN_SAMPLE, replace=False)]
        n_lists = int(np.clip(np.sqrt(n), 16, 4096))
        self.centroids = train_quantiser(sample.astype(np.float32), n_lists, seed=seed)
        self.trained_on = n
        label = nearest_centroid(matrix.astype(np.float32), self.centroids)
        bounds = np.cumsum([0] + [len(d) for d in sets.values()])
        self._lists = {a: label[bounds[i] : bounds[i + 1]] for i, a in enumerate(sets)}
        self._joined = None

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(matrix, owner: row -> number in ``ids``, list offsets or None), the rows sorted by
        list when the quantiser is trained; rebuilt after a change."""
        if self._joined is None:
            sets = self.sets
            ids = list(sets)
            dim = self.dim or 1
            matrix = (np.concatenate([sets[a] for a in ids]) if ids
                      else np.zeros((0, dim), np.uint8))  # fmt: skip
            owner = np.repeat(np.arange(len(ids), dtype=np.int32),
                              [len(sets[a]) for a in ids])  # fmt: skip
            offsets = None
            if self.centroids is not None and ids:
                label = np.concatenate([self._lists[a] for a in ids])
                order = np.argsort(label, kind="stable")
                matrix, owner = matrix[order], owner[order]
                offsets = np.searchsorted(label[order], np.arange(len(self.centroids) + 1))
            matrix.flags.writeable = False  # as a loaded one is: one compiled search, not two
            self._joined, self._joined_ids = (matrix, owner, offsets), ids
        return self._joined

    def _probes(self, q: np.ndarray, offsets: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """(ranges, probe): the row ranges (lists) and which of them each query searches; one
        range holding every row when the quantiser is not trained (exact search)."""
        if offsets is None or self.centroids is None:
            n = len(self._arrays()[0])
            return np.array([0, n], np.int64), np.zeros((len(q), 1), np.int64)
        probes = min(PROBES, len(self.centroids))
        d = q @ self.centroids.T
        d *= -2.0
        d += _sq_norms(self.centroids)[None, :]
        probe = np.argpartition(d, probes - 1, axis=1)[:, :probes]
        return offsets.astype(np.int64), probe.astype(np.int64)

    def votes(self, descriptors: np.ndarray) -> dict[str, float]:
        """Per asset, the votes of ``descriptors``: each one's nearest indexed descriptors
        (at most ``NEIGHBOURS``; among the lists it probes once the index is large) that are
        about as near as its nearest (within ``1 / RATIO`` of it, the ratio test) name the
        assets it may come from; it gives each of them ``1 / their number``. A distinctive
        descriptor gives its asset a whole vote; one that many assets share (or identical
        models registered many times) gives each a sliver."""
        matrix, owner, offsets = self._arrays()
        q = np.asarray(descriptors, np.float32)
        if len(matrix) == 0 or q.ndim != 2 or len(q) == 0 or q.shape[1] != matrix.shape[1]:
            return {}
        q = q[np.all(np.isfinite(q), axis=1)]
        q = np.ascontiguousarray(np.clip(q, 0.0, 1.0) * np.float32(QUANT), np.float32)
        if len(q) == 0:
            return {}
        ranges, probe = self._probes(q, offsets)
        best_d, best_r = _nearest_rows(q, matrix, ranges, probe, NEIGHBOURS)
        nearest = best_d[:, :1]
        keep = (best_r >= 0) & (best_d <= nearest * np.float32(1.0 / RATIO**2))
        r = np.nonzero(keep)[0]
        a = owner[best_r[keep]]
        pairs = np.unique(np.stack([r, a], axis=1), axis=0)  # each (query, asset) once
        per_query = np.bincount(pairs[:, 0], minlength=len(q))
        ids = self.ids
        votes = np.bincount(pairs[:, 1], 1.0 / per_query[pairs[:, 0]], len(ids))
        return {ids[i]: float(v) for i, v in enumerate(votes) if v > 0}

    # ------------------------------------------------------------------ persisted form

    def to_bytes(self) -> bytes:
        """The index as the registry keeps it (sealed by the repository), format 2: header,
        centroids (float32, quantised units), the listing (the indexed assets, then the rows read
        without descriptors: their ids as one UTF-8 block, one a line, and their stored-at times
        as int64 microseconds since the epoch), and the joined form: descriptors uint8 in search
        order, each row's asset number (int32), the lists' offsets (int64). Every array is laid
        out to be read back with ``np.frombuffer``, nothing parsed per row."""
        matrix, owner, offsets = self._arrays()
        present = self.ids
        indexed = set(present)
        absent = [a for a in self.seen if a not in indexed]
        n_lists = 0 if self.centroids is None else len(self.centroids)
        dim = self.dim or 0
        parts = [_INDEX_HEADER.pack(_INDEX_MAGIC, _INDEX_FORMAT, dim, n_lists, self.trained_on,
                                    len(present), len(absent), len(matrix))]  # fmt: skip
        rows, newest = (_NO_STAMP, None) if self.stamp is None else self.stamp
        parts.append(_STAMP.pack(rows, -1 if newest is None else _micros(newest)))
        if n_lists:
            parts.append(np.asarray(self.centroids, "<f4").tobytes())
        names = [*present, *absent]  # a set never read (built by hand): epoch, so stale
        listing = "\n".join(names).encode("utf-8")
        stamps = np.array([_micros(self.seen.get(a, _EPOCH)) for a in names], "<i8")
        parts += [struct.pack("<Q", len(listing)), listing, stamps.tobytes()]
        if len(matrix):
            parts += [np.ascontiguousarray(matrix, np.uint8).tobytes(),
                      owner.astype("<i4").tobytes()]  # fmt: skip
            if n_lists:
                parts.append(np.asarray(offsets, "<i8").tobytes())
        return b"".join(parts)

    @classmethod
    def from_bytes(cls, blob: bytes) -> DescriptorIndex:
        """Inverse of :meth:`to_bytes` (in the joined form only; format 1 still reads, its
        float16 rows quantised); ValueError for anything else (truncated, foreign, another
        format, numbers out of range)."""
        view = memoryview(blob)
        try:
            magic, fmt, dim, n_lists, trained_on, n_present, n_absent, total = (
                _INDEX_HEADER.unpack_from(view))  # fmt: skip
        except struct.error:
            raise ValueError("descriptor index too short") from None
        if magic != _INDEX_MAGIC:
            raise ValueError("not a descriptor index")
        if fmt not in (1, _INDEX_FORMAT):
            raise ValueError(f"descriptor index format {fmt}, this version reads 1 and "
                             f"{_INDEX_FORMAT}")  # fmt: skip
        at = _INDEX_HEADER.size
        n_names = n_present + n_absent
        stamp = None
        try:
            if fmt != 1:
                rows, newest = _STAMP.unpack_from(view, at)
                at += _STAMP.size
                if rows != _NO_STAMP:
                    stamp = (rows, None if newest < 0
                             else _EPOCH + timedelta(microseconds=newest))  # fmt: skip
            centroids = None
            if n_lists:
                centroids = np.frombuffer(view, "<f4", n_lists * dim, at).reshape(n_lists, dim)
                centroids = centroids.astype(np.float32)
                if fmt == 1:  # descriptor units then
                    centroids *= np.float32(QUANT)
                at += 4 * n_lists * dim
            (n_text,) = struct.unpack_from("<Q", view, at)
            at += 8
            text = bytes(view[at : at + n_text]).decode("utf-8")
            at += n_text
            lines = text.split("\n") if text else []
            if len(lines) != n_names:
                raise ValueError("listing has the wrong length")
            if fmt == 1:
                entries = []
                for line in lines:
                    name, when = line.split("\t")
                    entries.append((name, datetime.fromisoformat(when)))
            else:
                stamps = np.frombuffer(view, "<i8", n_names, at)
                at += 8 * n_names
                entries = [(name, _EPOCH + timedelta(microseconds=int(us)))
                           for name, us in zip(lines, stamps.tolist(), strict=True)]  # fmt: skip
            matrix = np.zeros((0, dim or 1), np.uint8)
            owner = np.zeros(0, np.int32)
            offsets = None
            if total:
                if fmt == 1:
                    matrix = quantised(np.frombuffer(view, "<f2", total * dim, at)
                                       .reshape(total, dim))  # fmt: skip
                    at += 2 * total * dim
                else:
                    matrix = np.frombuffer(view, np.uint8, total * dim, at).reshape(total, dim)
                    at += total * dim
                owner = np.frombuffer(view, "<i4", total, at)
                at += 4 * total
                if n_lists:
                    offsets = np.frombuffer(view, "<i8", n_lists + 1, at).astype(np.int64)
                    at += 8 * (n_lists + 1)
        except (struct.error, ValueError, UnicodeDecodeError, OverflowError) as exc:
            raise ValueError(f"descriptor index truncated or malformed ({exc})") from None
        if at != len(blob):
            raise ValueError("descriptor index has trailing bytes")
        if (
            (total and (owner.min() < 0 or owner.max() >= n_present
                        or np.any(np.bincount(owner, minlength=n_present) == 0)))
            or (n_present and not total)
            or (offsets is not None and (offsets[0] != 0 or offsets[-1] != total
                                         or np.any(np.diff(offsets) < 0)))
            or (n_lists and total and offsets is None)
        ):
            raise ValueError("descriptor index is inconsistent")
        index = cls(dim=dim or None, centroids=centroids, trained_on=int(trained_on),
                    stamp=stamp, stored_format=fmt)  # fmt: skip
        index.seen = dict(entries)
        if len(index.seen) != len(entries):
            raise ValueError("descriptor index lists an asset twice")
        index._sets = None if n_present else {}
        index._joined = (matrix, owner, offsets) if n_present else None
        index._joined_ids = [name for name, _ in entries[:n_present]]
        return index


def _micros(when: datetime) -> int:
    """Microseconds since the epoch of a stored-at time (naive: UTC, as SQLite gives it back)."""
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return (when - _EPOCH) // timedelta(microseconds=1)


def _open_rows(repo: Repository, ids: list[str], index: DescriptorIndex) -> None:
    """Open and index the descriptor sets of ``ids`` (a row that does not open or parse is
    recorded as read, with no descriptors: the repository or this logs why)."""
    for asset_id, stored_at, blob in repo.reference_indexes(ids=ids):
        index.seen[asset_id] = stored_at
        index.remove(asset_id)
        if blob is None:
            continue
        try:
            descriptors = parse_index_blob(blob)
        except ValueError as exc:
            log.warning("skipped the descriptors of asset %s: %s", asset_id, exc)
            continue
        index.add(asset_id, descriptors)


def update(repo: Repository, index: DescriptorIndex) -> bool:
    """Bring ``index`` up to date with the registry's reference rows: drop the assets deleted or
    re-referenced since, open only the rows it has not read; True if anything changed."""
    listing = repo.reference_listing()
    stale = [a for a, when in index.seen.items() if listing.get(a) != when]
    for asset_id in stale:
        del index.seen[asset_id]
        index.remove(asset_id)
    new = [a for a in listing if a not in index.seen]
    if new:
        _open_rows(repo, new, index)
    if stale or new:
        index.train()
    return bool(stale or new)


def load_persisted(repo: Repository) -> DescriptorIndex | None:
    """The index the registry keeps, or None: there is none, or it is refused (one logged line:
    it does not open under this master key or does not parse; the caller rebuilds)."""
    try:
        blob = repo.load_descriptor_index()
        if blob is None:
            return None
        return DescriptorIndex.from_bytes(blob)
    except (RegistryError, ValueError) as exc:
        log.warning("refused the stored descriptor index (rebuilding it from the references): "
                    "%s", exc)  # fmt: skip
        return None


def persist(repo: Repository, index: DescriptorIndex) -> None:
    """Store ``index`` in the registry, sealed; a registry that cannot be written to (read-only)
    keeps the one it has, logged: the index is a cache, a scan does not need it stored."""
    try:
        repo.store_descriptor_index(index.to_bytes())
    except Exception as exc:  # noqa: BLE001 - any storage failure leaves the cache stale only
        log.warning("could not store the descriptor index: %s", " ".join(str(exc).split()))


def descriptor_index(repo: Repository) -> DescriptorIndex:
    """The process's index over the registry, brought up to date (see the module docstring)."""
    database = repo.database
    stamp = repo.reference_stamp()
    index: DescriptorIndex | None = database.descriptor_index
    if index is not None and index.stamp == stamp:
        return index
    changed = False
    if index is None:
        index = load_persisted(repo)
        if index is None:
            index, changed = DescriptorIndex(), True
        changed |= index.stored_format != _INDEX_FORMAT  # an older layout: stored again
        index.stored_format = _INDEX_FORMAT
    if index.stamp != stamp:  # stored with the references as they are: no listing to diff
        changed |= update(repo, index)
    index.stamp = stamp
    database.descriptor_index = index
    if changed:
        persist(repo, index)
        log.debug("descriptor index: %d assets, %d descriptors, %d lists", len(index.ids),
                  index.size, 0 if index.centroids is None else len(index.centroids))
    return index


def refresh(repo: Repository) -> None:
    """Bring the registry's stored index up to date now (after an ingest or a reindex), so the
    next process's first scan opens nothing but the index."""
    descriptor_index(repo)


def shortlist(
    repo: Repository, descriptors: np.ndarray, k: int, *, min_votes: float = MIN_VOTES
) -> list[tuple[str, float]]:
    """At most ``k`` (asset id, votes) with at least ``min_votes``, most votes first."""
    if k <= 0:
        return []
    votes = descriptor_index(repo).votes(descriptors)
    ranked = sorted(((a, v) for a, v in votes.items() if v >= min_votes),
                    key=lambda item: (-item[1], item[0]))  # fmt: skip
    return ranked[:k]
