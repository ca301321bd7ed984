"""The partial-match shortlist: which registered assets a part of, or a scene holding, a suspect
may come from, by votes of nearest keypoint descriptors.

Each asset contributes a compact set of its reference's keypoint descriptors (at most
``INDEX_DESCRIPTORS``, float16), sealed under the master key with its reference
(:mod:`meshmark.db.repository.references`): they are computed from the original, so nothing of
them is stored in clear. The index is built in memory from the opened sets the first time a
process needs it, kept on the database object like the signature shortlist's matrix, and brought
up to date incrementally (only rows stored since the last build are opened) when assets are
added; a replaced or deleted row rebuilds it. A suspect's descriptor votes for the assets of its
nearest indexed descriptors, shared among every asset about as near (:meth:`DescriptorIndex.votes`,
a ratio test that tolerates look-alike assets); the assets with the most votes, and at least
``MIN_VOTES``, are shortlisted.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np

from meshmark.db.repository import Repository

log = logging.getLogger(__name__)

INDEX_DESCRIPTORS = 64  # per asset: what a registry of 10,000 assets keeps in memory
MIN_VOTES = 4  # fewer votes than this shortlists nobody
RATIO = 0.8  # Lowe's ratio test on descriptor distances
NEIGHBOURS = 16  # nearest indexed descriptors a suspect's descriptor looks at
CHUNK = 32768  # indexed descriptors compared with the suspect's at once
_MAGIC = b"MMDX"
_HEADER = struct.Struct("<4sII")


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


@dataclass
class DescriptorIndex:
    """Every asset's indexed descriptors in one matrix, and which asset each row is."""

    dim: int | None = None
    ids: list[str] = field(default_factory=list)
    seen: dict[str, datetime] = field(default_factory=dict)  # every row read, indexed or not
    blocks: list[np.ndarray] = field(default_factory=list)
    owners: list[np.ndarray] = field(default_factory=list)
    stamp: tuple[int, Any] | None = None
    _norms: np.ndarray | None = None

    def add(self, asset_id: str, descriptors: np.ndarray) -> None:
        """Index one asset's descriptors (a set of another length than the index's is skipped:
        it was made by another descriptor)."""
        if len(descriptors) == 0:
            return
        if self.dim is None:
            self.dim = descriptors.shape[1]
        if descriptors.shape[1] != self.dim:
            log.warning("skipped the descriptors of asset %s: length %d, the index's is %d",
                        asset_id, descriptors.shape[1], self.dim)
            return
        self.blocks.append(descriptors)
        self.owners.append(np.full(len(descriptors), len(self.ids), np.int32))
        self.ids.append(asset_id)
        self._norms = None

    @property
    def size(self) -> int:
        """How many descriptors are indexed."""
        return sum(len(b) for b in self.blocks)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if len(self.blocks) != 1 or self._norms is None:  # join what was added since
            matrix = np.vstack(self.blocks) if self.blocks else np.zeros((0, 1), np.float32)
            owner = np.concatenate(self.owners) if self.owners else np.zeros(0, np.int32)
            self.blocks, self.owners = [matrix], [owner]
            self._norms = np.einsum("ij,ij->i", matrix, matrix)
        return self.blocks[0], self.owners[0], self._norms

    def votes(self, descriptors: np.ndarray) -> dict[str, float]:
        """Per asset, the votes of ``descriptors``: each one's nearest indexed descriptors
        (at most ``NEIGHBOURS``) that are about as near as its nearest (within ``1 / RATIO`` of
        it, the ratio test) name the assets it may come from; it gives each of them ``1 / their
        number``. A distinctive descriptor gives its asset a whole vote; one that many assets
        share (or identical models registered many times) gives each a sliver."""
        matrix, owner, norms = self._arrays()
        q = np.asarray(descriptors, np.float32)
        if len(matrix) == 0 or q.ndim != 2 or len(q) == 0 or q.shape[1] != matrix.shape[1]:
            return {}
        q = q[np.all(np.isfinite(q), axis=1)]
        q_sq = np.einsum("ij,ij->i", q, q)[:, None]
        nearest = np.full(len(q), np.inf, np.float32)  # least squared distance so far
        rows, cols, dists = [], [], []
        slack = np.float32(1.0 / RATIO**2)
        for start in range(0, len(matrix), CHUNK):
            block = matrix[start : start + CHUNK]
            dist = q @ block.T  # squared distances, in place: |q|^2 - 2 q.b + |b|^2
            dist *= -2.0
            dist += q_sq
            dist += norms[start : start + CHUNK][None, :]
            nearest = np.minimum(nearest, dist.min(axis=1))
            # one pass: keep what is near the nearest found so far (filtered again below)
            r, c = np.nonzero(dist <= (np.maximum(nearest, 0.0) * slack)[:, None])
            rows.append(r)
            cols.append(c + start)
            dists.append(dist[r, c])
        r, c, d = np.concatenate(rows), np.concatenate(cols), np.concatenate(dists)
        near = d <= np.maximum(nearest[r], 0.0) * slack
        r, c, d = r[near], c[near], d[near]
        order = np.lexsort((d, r))  # by query, nearest first
        r, c = r[order], c[order]
        first = np.searchsorted(r, r)  # rank of each candidate within its query
        keep = np.arange(len(r)) - first < NEIGHBOURS
        r, a = r[keep], owner[c[keep]]
        pairs = np.unique(np.stack([r, a], axis=1), axis=0)  # each (query, asset) once
        per_query = np.bincount(pairs[:, 0], minlength=len(q))
        votes = np.bincount(pairs[:, 1], 1.0 / per_query[pairs[:, 0]], len(self.ids))
        return {self.ids[i]: float(v) for i, v in enumerate(votes) if v > 0}


def _read_rows(repo: Repository, since: datetime | None, index: DescriptorIndex) -> bool:
    """Index the rows stored at or after ``since``; False if one of them replaced a row the
    index already holds (the caller then rebuilds)."""
    for asset_id, stored_at, blob in repo.reference_indexes(since):
        if asset_id in index.seen:
            if index.seen[asset_id] == stored_at:
                continue
            return False
        index.seen[asset_id] = stored_at
        if blob is None:
            continue  # the repository logged why
        try:
            descriptors = parse_index_blob(blob)
        except ValueError as exc:
            log.warning("skipped the descriptors of asset %s: %s", asset_id, exc)
            continue
        index.add(asset_id, descriptors)
    return True


def descriptor_index(repo: Repository) -> DescriptorIndex:
    """The process's index over the registry, brought up to date (see the module docstring)."""
    database = repo.database
    stamp = repo.reference_stamp()
    index: DescriptorIndex | None = database.descriptor_index
    if index is not None and index.stamp == stamp:
        return index
    if (
        index is not None and index.stamp is not None and index.stamp[1] is not None
        and _read_rows(repo, index.stamp[1], index) and len(index.seen) == stamp[0]
    ):
        index.stamp = stamp  # only additions since the last build
        return index
    index = DescriptorIndex()
    _read_rows(repo, None, index)
    index.stamp = stamp
    database.descriptor_index = index
    log.debug("built the descriptor index: %d assets, %d descriptors", len(index.ids), index.size)
    return index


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
