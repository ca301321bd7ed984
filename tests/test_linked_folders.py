"""A symlinked folder under the INBOX (or a batch folder) is never followed, and says so.

Following it could read (and archive) files from anywhere on the machine; ignoring it silently
left a user waiting for copies that never came. The daemon logs one ``skipped`` line per link
(``outcome: "linked_folder"``) and leaves it and its files where they are; ``batch`` counts it
as refused, with the same reason.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from test_daemon import ThreadDaemon, daemons, drop, model_bytes, setup  # noqa: F401 (fixtures)

from meshmark.pipeline import daemon as daemon_module
from meshmark.pipeline.inbox import LINKED_FOLDER_REASON, plan_folder


def _outside(tmp_path: Path) -> Path:
    """A folder outside the INBOX holding a model."""
    elsewhere = tmp_path / "elsewhere" / "deep"
    elsewhere.mkdir(parents=True)
    (elsewhere / "secret.ply").write_bytes(model_bytes(tmp_path))
    return elsewhere.parent


def test_a_batch_refuses_a_symlinked_folder_naming_why(tmp_path: Path) -> None:
    models = tmp_path / "models"
    models.mkdir()
    (models / "a.ply").write_bytes(model_bytes(tmp_path))
    (models / "linked").symlink_to(_outside(tmp_path), target_is_directory=True)
    plans, refused = plan_folder(models, tmp_path / "out", ["alice"])
    assert [p.relative_path.name for p in plans] == ["a.ply"]  # nothing read through the link
    assert refused == [(models / "linked", LINKED_FOLDER_REASON)]


def test_the_daemon_logs_a_symlinked_folder_once_and_leaves_it(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon],  # noqa: F811 (fixtures)
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(daemon_module, "RESCAN_SECONDS", 0.1)  # several rescans meet the link
    inbox, outbox = setup["inbox"], setup["outbox"]
    owner = "alice"
    target = _outside(inbox.parent)
    link = inbox / owner / "linked"
    link.parent.mkdir(parents=True)
    link.symlink_to(target, target_is_directory=True)
    daemon = daemons()
    drop(inbox, f"{owner}/model.ply", model_bytes(inbox.parent))
    daemon.wait_for(lambda e: e["event"] == "archived")
    skipped = daemon.wait_for(lambda e: e.get("outcome") == "linked_folder")[0]
    time.sleep(1.0)
    assert skipped["event"] == "skipped" and skipped["file"] == str(link)
    assert skipped["reason"] == LINKED_FOLDER_REASON
    daemon.stop()
    assert len([e for e in daemon.events if e.get("outcome") == "linked_folder"]) == 1
    assert link.is_symlink() and (target / "deep" / "secret.ply").exists()
    assert not list(outbox.rglob("secret.ply"))
