"""A model dropped with its side files (OBJ materials and textures, a glTF buffer).

An asset store's drop is a model's folder as exported: ``chair.obj``, ``chair.mtl``,
``wood.png``; or ``robot.gltf`` and ``robot.bin``. The side files are not jobs of their own:
they go out with the model that names them, and are neither quarantined as "unsupported" nor
counted as a batch's failures.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from meshfiles import write_gltf, write_obj
from test_daemon import STABILITY, ThreadDaemon, daemons, drop, setup  # noqa: F401 (fixtures)

from meshmark.pipeline.inbox import plan_folder
from meshmark.testing.shapes import icosphere

TEXTURE = bytes(range(256)) * 64  # 16 KB


def _obj_drop(folder: Path, stem: str = "chair") -> tuple[Path, bytes]:
    mesh = icosphere(3)
    model = write_obj(folder / f"{stem}.obj", mesh.vertices, mesh.faces,
                      header=f"mtllib {stem}.mtl\nusemtl wood")
    material = f"newmtl wood\nKd 0.8 0.6 0.4\nmap_Kd textures/{stem}.png\n".encode()
    (folder / f"{stem}.mtl").write_bytes(material)
    return model, material


def test_side_files_are_not_jobs_of_a_batch(tmp_path: Path) -> None:
    models = tmp_path / "models"
    (models / "textures").mkdir(parents=True)
    _obj_drop(models)
    (models / "textures" / "chair.png").write_bytes(TEXTURE)
    mesh = icosphere(2)
    write_gltf(models / "robot.gltf", mesh.vertices, mesh.faces)
    plans, refused = plan_folder(models, tmp_path / "out", ["alice"])
    assert sorted(p.relative_path.name for p in plans) == ["chair.obj", "robot.gltf"]
    assert refused == []


@pytest.mark.slow
def test_a_model_dropped_with_its_material_texture_and_buffer_keeps_them(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon]  # noqa: F811 (fixtures)
) -> None:
    inbox, outbox = setup["inbox"], setup["outbox"]
    staging = inbox.parent / "staging"
    (staging / "textures").mkdir(parents=True)
    _, material = _obj_drop(staging)
    mesh = icosphere(3)
    write_gltf(staging / "robot.gltf", mesh.vertices * 2.0, mesh.faces)
    buffer = (staging / "robot.bin").read_bytes()
    daemon = daemons()
    # An exporter writes the buffer and the material first, the model, then the texture slowly.
    drop(inbox, "bob/robot.bin", buffer)
    drop(inbox, "bob/robot.gltf", (staging / "robot.gltf").read_bytes())
    drop(inbox, "alice/chair.mtl", material)
    drop(inbox, "alice/chair.obj", (staging / "chair.obj").read_bytes())
    texture = inbox / "alice" / "textures" / "chair.png"
    texture.parent.mkdir()
    with open(texture, "wb") as handle:  # 8 chunks 0.2 s apart, each gap < the stability delay
        for i in range(8):
            handle.write(TEXTURE[i * 2048:(i + 1) * 2048])
            handle.flush()
            time.sleep(0.2)
    daemon.wait_for(lambda e: e["event"] == "delivered", count=2)
    time.sleep(4 * STABILITY)
    daemon.stop()
    assert not daemon.of("quarantined"), daemon.of("quarantined")
    assert (outbox / "alice" / "chair.mtl").read_bytes() == material
    assert (outbox / "alice" / "textures" / "chair.png").read_bytes() == TEXTURE
    assert (outbox / "bob" / "robot.bin").is_file()
    assert {Path(e["file"]).name for e in daemon.of("delivered")} == {"chair.obj", "robot.gltf"}
    # Left in the INBOX (a texture may serve several models), logged once each.
    assert texture.read_bytes() == TEXTURE and (inbox / "bob" / "robot.bin").is_file()
    skipped = [Path(e["file"]).name for e in daemon.of("skipped")]
    assert sorted(skipped) == ["chair.mtl", "chair.png", "robot.bin"]
    assert setup["repo"].journal.counts()["failed"] == 0


@pytest.mark.parametrize("inside", ["out", "."])
def test_a_batch_refuses_an_outbox_inside_its_folder(
    tmp_path: Path, meshmark_home: Path, inside: str
) -> None:
    """The next run would read the delivered copies as models: marked twice, new assets."""
    from meshmark.core.errors import MeshmarkError
    from meshmark.pipeline.batch import run_batch
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository

    models = tmp_path / "models"
    models.mkdir()
    settings = load_settings(home=meshmark_home, environ={})
    repo = open_repository(settings, create=True)
    try:
        with pytest.raises(MeshmarkError, match="outbox must not be inside"):
            run_batch(models, models / inside, owner_ids=["alice"], settings=settings,
                      repo=repo, workers=1)
    finally:
        repo.close()


class _BrokerDownExecutor:
    """The in-process executor of test_daemon, refusing its first submissions as a Celery
    executor does while its broker is unreachable (kombu raises OperationalError)."""

    def __new__(cls, settings: Any, repo: Any, refusals: int) -> Any:
        from test_daemon import InlineExecutor

        class Flaky(InlineExecutor):
            left = refusals

            def submit(self, job_id: int) -> None:
                if Flaky.left > 0:
                    Flaky.left -= 1
                    raise ConnectionError(
                        "Error 111 connecting to redis://:hunter2@127.0.0.1:6391/0.")
                super().submit(job_id)

        return Flaky(settings, repo)


def test_a_broker_outage_is_logged_and_retried_without_stopping_the_daemon(
    setup: dict[str, Any], daemons: Callable[..., ThreadDaemon], tmp_path: Path  # noqa: F811
) -> None:
    from test_daemon import model_bytes

    daemon = daemons(_BrokerDownExecutor(setup["settings"], setup["repo"], refusals=2))
    drop(setup["inbox"], "alice/a.ply", model_bytes(tmp_path))
    [delivered] = daemon.wait_for(lambda e: e["event"] == "delivered", timeout=90)
    daemon.stop()
    refused = [e for e in daemon.events if e.get("outcome") == "submit_failed"]
    assert len(refused) == 2 and delivered["owner"] == "alice"
    assert all("hunter2" not in json.dumps(e) for e in daemon.events)
    assert "***" in refused[0]["error"]
