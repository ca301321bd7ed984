"""``meshmark demo``: the whole story on a generated model, offline, in a throw-away home.

A sculpted-looking blob is written as PLY, a registry is initialised, three owners each get a
marked copy, one copy leaks through an attack (noise, then decimation), and the scan names its
owner with the false-alarm probability; an unmarked model of another shape gives no match.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meshmark.core.mesh import Mesh
from meshmark.db.database import default_url
from meshmark.pipeline.admin import init_registry
from meshmark.pipeline.config import Settings, load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.scan import MATCH, NO_MATCH, scan_file
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

DEMO_OWNERS = (
    ("alice", "Alice Archer", "alice@example.com"),
    ("bob", "Bob Builder", "bob@example.com"),
    ("carol", "Carol Carver", "carol@example.com"),
)
LEAKER = "bob"
NOISE_LEVEL = 0.003  # 0.3 % of the mean vertex-centroid distance
SIMPLIFICATION = 0.30  # 30 % of the faces collapsed
UNMARKED_SEED = 11


@dataclass
class DemoReport:
    """What happened, for the summary (and ``--json``)."""

    home: Path
    asset_id: str = ""
    copies: list[dict[str, Any]] = field(default_factory=list)
    leaked_owner: str = LEAKER
    attack: str = ""
    leak_scan: dict[str, Any] = field(default_factory=dict)
    unmarked_scan: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def named_owner(self) -> str | None:
        """The owner the leak scan names, if it matched."""
        best = self.leak_scan.get("best")
        return best["owner_id"] if self.leak_scan.get("verdict") == MATCH and best else None

    @property
    def ok(self) -> bool:
        """The story played out: the leaker is named, the unmarked model is not matched."""
        return (
            self.named_owner == self.leaked_owner
            and self.unmarked_scan.get("verdict") == NO_MATCH
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "home": str(self.home),
            "asset_id": self.asset_id,
            "copies": self.copies,
            "leaked_owner": self.leaked_owner,
            "attack": self.attack,
            "named_owner": self.named_owner,
            "leak_scan": self.leak_scan,
            "unmarked_scan": self.unmarked_scan,
            "seconds": round(self.seconds, 2),
        }


def run_demo(
    home: Path | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> DemoReport:
    """Play the story in ``home`` (a temporary folder, removed afterwards, when None)."""
    if home is not None:
        Path(home).mkdir(parents=True, exist_ok=True)
        return _run(Path(home), progress or (lambda _: None))
    with tempfile.TemporaryDirectory(prefix="meshmark-demo-") as tmp:
        return _run(Path(tmp), progress or (lambda _: None))


def _run(home: Path, say: Callable[[str], None]) -> DemoReport:
    started = time.perf_counter()
    # Never the user's registry: the demo's database is in its own home, whatever MESHMARK_DB says.
    settings: Settings = load_settings(home=home, db_url=default_url(home), environ={})
    report = DemoReport(home=home)
    models = home / "models"
    source = models / "sculpture.ply"
    say("generating a 10k-vertex model")
    model = blob()
    write_ply_mesh(source, model.vertices, model.faces)

    say("initialising the registry")
    init_registry(settings)
    repo = open_repository(settings)
    try:
        for owner_id, name, email in DEMO_OWNERS:
            repo.add_owner(owner_id, name=name, email=email)
        say("embedding one copy per owner")
        issued = embed_file(
            source, [o for o, _, _ in DEMO_OWNERS], home / "delivered",
            settings=settings, repo=repo,
        )
        report.asset_id = issued[0].asset_id
        report.copies = [i.to_dict() for i in issued]

        leaked_copy = next(i.output for i in issued if i.owner_id == LEAKER)
        report.attack = f"noise {NOISE_LEVEL:.1%} + {SIMPLIFICATION:.0%} simplification"
        say(f"leaking {LEAKER}'s copy through {report.attack}")
        document = read_mesh(leaked_copy)
        leaked = attacks.simplify(
            attacks.add_noise(Mesh.from_arrays(document.positions, document.faces), NOISE_LEVEL),
            SIMPLIFICATION,
        )
        leak_file = home / "leaked" / "found-online.ply"
        write_ply_mesh(leak_file, leaked.vertices, leaked.faces)
        say("scanning the leak")
        report.leak_scan = scan_file(leak_file, settings=settings, repo=repo).to_dict()

        unmarked = blob(seed=UNMARKED_SEED)
        unmarked_file = home / "leaked" / "unrelated.ply"
        write_ply_mesh(unmarked_file, unmarked.vertices, unmarked.faces)
        say("scanning an unmarked model")
        report.unmarked_scan = scan_file(unmarked_file, settings=settings, repo=repo).to_dict()
    finally:
        repo.close()
    report.seconds = time.perf_counter() - started
    return report
