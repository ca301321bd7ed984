"""The partial-match shortlist (meshmark.pipeline.shortlist): a distinctive descriptor votes for
its asset, look-alike assets share their votes, descriptor sets round-trip; the inverted file
shortlists what exact search does; the index persisted in the registry (sealed) reloads without
opening the sets, is brought up to date incrementally, drops deleted and replaced assets, and a
corrupt one is refused in one line and rebuilt."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import delete

from meshmark.db import crypto
from meshmark.db.database import open_database
from meshmark.db.models import Asset, AssetReferenceRow, DescriptorIndexRow
from meshmark.db.repository import Repository
from meshmark.pipeline import shortlist as shortlist_mod
from meshmark.pipeline.shortlist import (
    INDEX_DESCRIPTORS,
    DescriptorIndex,
    descriptor_index,
    index_blob,
    parse_index_blob,
    shortlist,
)


def test_a_descriptor_set_round_trips_and_is_capped() -> None:
    d = np.random.default_rng(0).random((200, 33)).astype(np.float32)
    back = parse_index_blob(index_blob(d))
    assert back.shape == (INDEX_DESCRIPTORS, 33)
    assert index_blob(d) == index_blob(d)  # a seeded choice: reindexing is idempotent
    nearest = np.min(np.linalg.norm(back[:, None, :] - d[None, :, :], axis=2), axis=1)
    assert np.all(nearest < 1e-2)  # each kept row is one of the set's, to float16 precision
    with pytest.raises(ValueError):
        parse_index_blob(b"MMDX" + b"\x00" * 3)


def test_votes_go_to_the_asset_whose_descriptors_the_suspect_has() -> None:
    rng = np.random.default_rng(1)
    sets = {f"a{i}": rng.random((40, 33)).astype(np.float32) for i in range(5)}
    index = DescriptorIndex()
    for asset_id, d in sets.items():
        index.add(asset_id, d)
    suspect = sets["a3"][:15] + rng.normal(0, 1e-3, (15, 33)).astype(np.float32)
    votes = index.votes(suspect)
    assert max(votes, key=votes.get) == "a3" and votes["a3"] >= 14


def test_look_alike_assets_share_their_votes() -> None:
    rng = np.random.default_rng(2)
    same = rng.random((40, 33)).astype(np.float32)
    index = DescriptorIndex()
    for i in range(4):
        index.add(f"copy{i}", same)
    index.add("other", rng.random((40, 33)).astype(np.float32))
    votes = index.votes(same[:20])
    assert all(votes[f"copy{i}"] == pytest.approx(5.0) for i in range(4))
    assert votes.get("other", 0.0) < 1.0


# --------------------------------------------------------------------------- the inverted file


def _clustered_sets(n_assets: int, seed: int) -> dict[str, np.ndarray]:
    """Per asset 64 descriptors drawn near a shared vocabulary (as real FPFH histograms of
    look-alike surfaces are), plus noise: a crowded space for the ratio test."""
    rng = np.random.default_rng(seed)
    vocabulary = rng.random((600, 33)).astype(np.float32) ** 2
    return {
        f"a{i:04d}": vocabulary[rng.choice(600, 64)]
        + rng.normal(0, 0.02, (64, 33)).astype(np.float32)
        for i in range(n_assets)
    }


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_inverted_file_shortlists_what_exact_search_does(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(shortlist_mod, "EXACT_BELOW", 2000)
    sets = _clustered_sets(300, seed)
    index = DescriptorIndex()
    for asset_id, d in sets.items():
        index.add(asset_id, d)
    rng = np.random.default_rng(100 + seed)
    targets = list(rng.choice(list(sets), 8, replace=False))
    exact = {}
    for t in targets:  # exact: before the quantiser is trained
        exact[t] = index.votes(sets[t][:30] + rng.normal(0, 5e-3, (30, 33)).astype(np.float32))
    index.train()
    assert index.centroids is not None and len(index.centroids) == int(np.sqrt(index.size))
    agree = 0
    rng = np.random.default_rng(100 + seed)  # the same suspects again
    rng.choice(list(sets), 8, replace=False)
    for t in targets:
        approx = index.votes(sets[t][:30] + rng.normal(0, 5e-3, (30, 33)).astype(np.float32))
        assert max(exact[t], key=exact[t].get) == t  # the test's premise
        agree += max(approx, key=approx.get) == t
        assert approx[t] >= 0.8 * exact[t][t]
    assert agree == len(targets)


def test_an_index_round_trips_and_garbage_is_refused() -> None:
    index = DescriptorIndex()
    sets = _clustered_sets(40, 3)
    for asset_id, d in sets.items():
        index.add(asset_id, d)
        index.seen[asset_id] = datetime(2026, 12, 18, 1, 2, 3, tzinfo=UTC)
    index.seen["empty"] = datetime(2026, 12, 18, tzinfo=UTC)  # a row with no descriptors
    back = DescriptorIndex.from_bytes(index.to_bytes())
    assert back.seen == index.seen and back.ids == index.ids
    q = sets["a0007"][:20]
    assert back.votes(q) == pytest.approx(index.votes(q))
    blob = index.to_bytes()
    for bad in (b"", blob[:10], blob[:-3], blob + b"\x00", b"MMDX" + blob[4:],
                blob[:4] + b"\x09" + blob[5:]):
        with pytest.raises(ValueError):
            DescriptorIndex.from_bytes(bad)


# ------------------------------------------------------------------ persisted in the registry


@pytest.fixture
def repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Repository]:
    monkeypatch.delenv(crypto.MASTER_KEY_ENV, raising=False)
    database = open_database(f"sqlite:///{tmp_path / 'r.db'}", tmp_path / "home", create=True)
    yield Repository(database)
    database.close()


def _register(repo: Repository, seed: int, descriptors: np.ndarray) -> str:
    return repo.add_asset(
        source_sha256=f"{seed:064x}", name=f"m{seed}", n_vertices=10, n_faces=20,
        signature=np.ones(16, np.float32) * seed, profile="robust", n_bits=64,
        key_blob=b"key" + bytes([seed]), reference=(b"ref", index_blob(descriptors, seed=seed)),
    ).id


def _new_process(repo: Repository) -> Repository:
    """The same registry as a fresh process sees it: nothing cached in memory."""
    repo.database.descriptor_index = None
    return repo


class _Opened:
    """Counts the descriptor sets a process opens (decrypts)."""

    def __init__(self, repo: Repository, monkeypatch: pytest.MonkeyPatch) -> None:
        self.ids: list[str] = []
        real = repo.reference_indexes

        def counting(*args, **kwargs):
            rows = real(*args, **kwargs)
            self.ids += [a for a, _, _ in rows]
            return rows

        monkeypatch.setattr(repo, "reference_indexes", counting)


def test_the_index_is_persisted_sealed_and_reloaded_without_opening_the_sets(
    repo: Repository, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(shortlist_mod, "EXACT_BELOW", 500)
    sets = _clustered_sets(20, 4)
    ids = {_register(repo, i, d): d for i, d in enumerate(sets.values())}
    built = descriptor_index(repo)
    assert built.centroids is not None and set(built.ids) == set(ids)
    with repo.database.read() as session:
        row = session.get(DescriptorIndexRow, "partial-match")
    assert row is not None
    plain = built.to_bytes()
    assert plain[:4] not in row.ciphertext and plain[200:240] not in row.ciphertext
    opened = _Opened(repo, monkeypatch)
    listed = []
    real_listing = repo.reference_listing
    monkeypatch.setattr(repo, "reference_listing", lambda: listed.append(1) or real_listing())
    again = descriptor_index(_new_process(repo))
    assert opened.ids == [] and again is not built
    assert listed == []  # stored with the references' stamp: nothing to diff
    target = next(iter(ids))
    q = ids[target][:25]
    assert again.votes(q) == pytest.approx(built.votes(q))
    assert shortlist(repo, q, 3)[0][0] == target


def test_the_stored_index_is_brought_up_to_date_incrementally(
    repo: Repository, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(shortlist_mod, "EXACT_BELOW", 500)
    sets = list(_clustered_sets(24, 5).values())
    first = [_register(repo, i, sets[i]) for i in range(20)]
    descriptor_index(repo)
    centroids = descriptor_index(repo).centroids
    added = [_register(repo, i, sets[i]) for i in range(20, 24)]
    opened = _Opened(repo, monkeypatch)
    grown = descriptor_index(_new_process(repo))
    assert sorted(opened.ids) == sorted(added)  # only the new rows are opened
    assert set(grown.ids) == set(first + added)
    assert grown.centroids is not None and np.array_equal(grown.centroids, centroids)
    assert shortlist(repo, sets[22][:25], 3)[0][0] == added[2]
    opened.ids.clear()  # and the stored index now holds them: the next process opens nothing
    descriptor_index(_new_process(repo))
    assert opened.ids == []


def test_a_deleted_or_replaced_asset_leaves_the_index(
    repo: Repository, monkeypatch: pytest.MonkeyPatch
) -> None:
    sets = list(_clustered_sets(6, 6).values())
    ids = [_register(repo, i, sets[i]) for i in range(6)]
    assert shortlist(repo, sets[2][:25], 3)[0][0] == ids[2]
    with repo.database.write() as session:
        session.execute(delete(AssetReferenceRow).where(AssetReferenceRow.asset_id == ids[2]))
        session.execute(delete(Asset).where(Asset.id == ids[2]))
    for process in (repo, _new_process(repo)):  # the process that had it, and a fresh one
        assert ids[2] not in descriptor_index(process).ids
        assert all(a != ids[2] for a, _ in shortlist(process, sets[2][:25], 3))
    repo.store_reference(ids[4], b"ref", index_blob(sets[2], seed=4))  # now looks like 2 did
    assert shortlist(repo, sets[2][:25], 3)[0][0] == ids[4]
    opened = _Opened(repo, monkeypatch)
    assert shortlist(_new_process(repo), sets[2][:25], 3)[0][0] == ids[4]
    assert opened.ids == []


@pytest.mark.parametrize("damage", ["tamper", "garbage", "other key"])
def test_a_corrupt_stored_index_is_refused_in_one_line_and_rebuilt(
    repo: Repository, damage: str, caplog: pytest.LogCaptureFixture
) -> None:
    sets = list(_clustered_sets(5, 7).values())
    ids = [_register(repo, i, sets[i]) for i in range(5)]
    descriptor_index(repo)
    with repo.database.write() as session:
        row = session.get(DescriptorIndexRow, "partial-match")
        if damage == "tamper":
            row.ciphertext = bytes([row.ciphertext[0] ^ 1]) + row.ciphertext[1:]
        elif damage == "garbage":  # sealed properly, but not an index
            row.nonce, row.ciphertext = crypto.encrypt_key_blob(
                repo.database.master_key, b"MMDI" + b"\x00" * 30, "descriptor-index/partial-match"
            )
        else:
            row.master_key_id = "0" * 16
    with caplog.at_level(logging.WARNING, logger="meshmark.pipeline.shortlist"):
        assert shortlist(_new_process(repo), sets[3][:25], 3)[0][0] == ids[3]
    refused = [r for r in caplog.records if "refused the stored descriptor index" in r.message]
    assert len(refused) == 1 and "\n" not in refused[0].getMessage()
    caplog.clear()  # rebuilt and stored again: the next process takes it
    with caplog.at_level(logging.WARNING, logger="meshmark.pipeline.shortlist"):
        descriptor_index(_new_process(repo))
    assert "refused" not in caplog.text


def _format_1(index: DescriptorIndex, sets: dict[str, np.ndarray]) -> bytes:
    """The layout the previous version stored (float16 rows, text listing), for the upgrade."""
    import struct

    ids = list(sets)
    matrix = np.concatenate([sets[a] for a in ids]).astype("<f2")
    owner = np.repeat(np.arange(len(ids), dtype="<i4"), [len(sets[a]) for a in ids])
    listing = "\n".join(f"{a}\t{index.seen[a].isoformat()}" for a in ids).encode()
    header = struct.pack("<4sIIIQIIQ", b"MMDI", 1, 33, 0, 0, len(ids), 0, len(matrix))
    return b"".join([header, struct.pack("<Q", len(listing)), listing, matrix.tobytes(),
                     owner.tobytes()])


def test_an_index_stored_by_the_previous_version_reads_and_is_stored_again(
    repo: Repository, monkeypatch: pytest.MonkeyPatch
) -> None:
    sets = list(_clustered_sets(6, 8).values())
    ids = [_register(repo, i, sets[i]) for i in range(6)]
    current = descriptor_index(repo)
    stored = {a: parse_index_blob(blob) for a, _, blob in repo.reference_indexes()}
    old = _format_1(current, stored)
    back = DescriptorIndex.from_bytes(old)
    assert back.seen == current.seen and back.stored_format == 1
    q = sets[3][:25]
    assert back.votes(q) == pytest.approx(current.votes(q))
    repo.store_descriptor_index(old)
    opened = _Opened(repo, monkeypatch)
    assert shortlist(_new_process(repo), q, 3)[0][0] == ids[3]
    assert opened.ids == []  # read, not rebuilt from the references
    assert DescriptorIndex.from_bytes(repo.load_descriptor_index()).stored_format == 2


def test_embed_of_a_new_asset_stores_the_index_with_it(
    meshmark_home: Path, small_blob_mesh, tmp_path: Path, write_ply
) -> None:
    from typer.testing import CliRunner

    from meshmark.pipeline.cli import app
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository

    runner = CliRunner()
    for args in (["init"], ["owners", "add", "alice"],
                 ["embed", str(write_ply(tmp_path / "m.ply", small_blob_mesh)), "--owner",
                  "alice", "--out", str(tmp_path / "out.ply")]):  # fmt: skip
        done = runner.invoke(app, args)
        assert done.exit_code == 0, done.output
    repo = open_repository(load_settings(home=meshmark_home, environ={}))
    try:
        stored = DescriptorIndex.from_bytes(repo.load_descriptor_index())  # no scan has run
        assert stored.stamp == repo.reference_stamp()
        assert stored.ids == list(repo.reference_listing())
    finally:
        repo.close()
