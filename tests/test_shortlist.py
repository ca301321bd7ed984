"""The partial-match shortlist's votes (meshmark.pipeline.shortlist): a distinctive descriptor
votes for its asset, look-alike assets share their votes, descriptor sets round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark.pipeline.shortlist import (
    INDEX_DESCRIPTORS,
    DescriptorIndex,
    index_blob,
    parse_index_blob,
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
