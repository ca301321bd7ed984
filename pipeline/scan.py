"""The forensic use cases: blind scan across the registry, and verify of one (asset, owner) pair.

A scan reads the file once, welds it, computes its shape signature and, per embedding profile
among the shortlisted assets, one key-independent analysis. The ``shortlist_k`` assets nearest by
signature (plus any asset whose issued copy has exactly this file's hash) are tested: each key is
decrypted, every owner that was issued a copy of the asset becomes a candidate, and
``api.detect`` scores them all with the Bonferroni correction for the total number of
(asset, owner) pairs planned (the scan may stop at the first match: every probability already
counts the pairs it did not reach). So the cost is flat in the registry size (the shortlist) and the
reported probability is honest about how many candidates were looked at. Every scan is appended
to the audit log.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meshmark.core import api
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.signature import shape_signature
from meshmark.core.statistics import MatchScore
from meshmark.db.errors import RegistryError
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.embed import load_asset_key
from meshmark.pipeline.files import sha256_file
from meshmark.plugins.cleaning import weld_and_clean
from meshmark.plugins.formats import read_mesh

log = logging.getLogger(__name__)

MATCH = "match"
NO_MATCH = "no_match"


@dataclass(frozen=True)
class Candidate:
    """The evidence for one (asset, owner) pair."""

    asset_id: str
    owner_id: str
    score: MatchScore
    verdict: str

    def to_dict(self) -> dict[str, Any]:
        """CANDIDATE of the public contract, plus ``log10_false_alarm``."""
        return {
            "asset_id": self.asset_id,
            "owner_id": self.owner_id,
            "bits_total": self.score.bits_total,
            "bits_agree": self.score.bits_agree,
            "erasures": self.score.erasures,
            "bit_accuracy": self.score.bit_accuracy,
            "false_alarm_probability": self.score.false_alarm_probability,
            "log10_false_alarm": self.score.log10_false_alarm,
            "verdict": self.verdict,
        }


@dataclass(frozen=True)
class ScanResult:
    """What ``meshmark scan`` reports for one file."""

    file: Path
    file_sha256: str
    verdict: str
    candidates: list[Candidate] = field(default_factory=list)
    assets_tested: int = 0
    pairs_tested: int = 0
    skipped_assets: list[str] = field(default_factory=list)

    @property
    def best(self) -> Candidate | None:
        """The most significant candidate (lowest false-alarm probability)."""
        return self.candidates[0] if self.candidates else None

    def to_dict(self) -> dict[str, Any]:
        """``{"file", "verdict", "best", "candidates"}`` plus how much was tested."""
        best = self.best
        return {
            "file": str(self.file),
            "verdict": self.verdict,
            "best": best.to_dict() if best is not None else None,
            "candidates": [c.to_dict() for c in self.candidates],
            "assets_tested": self.assets_tested,
            "pairs_tested": self.pairs_tested,
            "skipped_assets": list(self.skipped_assets),
        }


def verdict_for(score: MatchScore, threshold: float) -> str:
    """``match`` iff the false-alarm probability is at most the threshold."""
    return MATCH if score.false_alarm_probability <= threshold else NO_MATCH


def _read_analysis_mesh(path: Path) -> Mesh:
    document = read_mesh(path)
    return weld_and_clean(document.positions, document.faces).mesh


def _shortlist(repo: Repository, mesh: Mesh, file_sha256: str, k: int) -> list[str]:
    """Nearest assets by signature; an exact copy's asset is always included (and first)."""
    assets = repo.shortlist(shape_signature(mesh), k)
    exact = repo.find_issue_by_output_hash(file_sha256)
    if exact is not None:
        assets = [exact.asset_id] + [a for a in assets if a != exact.asset_id]
    return assets


def scan_file(path: str | Path, *, settings: Settings, repo: Repository) -> ScanResult:
    """Search the registry blindly for the asset and owner ``path`` was marked for."""
    path = Path(path)
    file_sha256 = sha256_file(path)
    mesh = _read_analysis_mesh(path)
    asset_ids = _shortlist(repo, mesh, file_sha256, settings.shortlist_k)

    # Load the candidates first: the correction needs their total before any is scored. One
    # query each for the owners and the keys of the whole shortlist, not one per asset (see
    # bench/scan/RESULTS.md for what that costs).
    issued = repo.owners_of_assets(asset_ids)
    plan = [(asset_id, issued[asset_id]) for asset_id in asset_ids if asset_id in issued]
    n_candidates = sum(len(owners) for _, owners in plan)
    sealed = repo.sealed_keys(asset_id for asset_id, _ in plan)  # opened one by one, if tested

    analyses: dict[str, Any] = {}
    candidates: list[Candidate] = []
    skipped: list[str] = []
    tested = 0
    for asset_id, owners in plan:
        if asset_id not in sealed:
            raise RegistryError(f"no key stored for asset {asset_id}")
        key = AssetKey.from_bytes(repo.open_key(sealed.pop(asset_id)))  # the secret: never log it
        if key.profile not in analyses:  # a file the profile cannot analyse is the file's error
            analyses[key.profile] = api.analyze(mesh, profile=key.profile)
        try:
            codewords = {owner: owner_codeword(key.secret, owner, key.n_bits) for owner in owners}
            scores = api.detect(
                analyses[key.profile], key, codewords, n_candidates=n_candidates,
                stop_below=settings.match_threshold,
            )
        except (MeshmarkError, KeyError, ValueError) as exc:
            # One asset whose key this version cannot use (e.g. an older key format) must not
            # stop the search of the others; it is reported in the result and on stderr.
            log.warning("skipped asset %s while scanning %s: %s", asset_id, path,
                        exc if isinstance(exc, MeshmarkError) else type(exc).__name__)
            skipped.append(asset_id)
            continue
        tested += 1
        for owner, score in scores.items():
            candidates.append(
                Candidate(asset_id, owner, score, verdict_for(score, settings.match_threshold))
            )
        # Assets come nearest signature first; once one matches, the rest need not be tried:
        # every probability above is already corrected for all n_candidates pairs planned.
        if any(c.verdict == MATCH for c in candidates):
            break
    candidates.sort(key=lambda c: (c.score.log10_false_alarm, c.asset_id, c.owner_id))
    verdict = candidates[0].verdict if candidates else NO_MATCH
    result = ScanResult(
        file=path,
        file_sha256=file_sha256,
        verdict=verdict,
        candidates=candidates[: settings.report_candidates],
        assets_tested=tested,
        pairs_tested=n_candidates,
        skipped_assets=skipped,
    )
    _audit(repo, result, mode="scan")
    best = result.best
    log.info(
        "scanned %s: %s (%d assets, %d pairs%s)", path, verdict, len(plan), n_candidates,
        f", best {best.asset_id}/{best.owner_id} log10 p {best.score.log10_false_alarm:.1f}"
        if best else "",
    )
    return result


def verify_file(
    path: str | Path,
    asset_id: str,
    owner_id: str,
    *,
    settings: Settings,
    repo: Repository,
) -> Candidate:
    """Test one (asset, owner) pair whatever the verdict (one candidate: no correction)."""
    path = Path(path)
    asset = repo.get_asset(asset_id)
    repo.get_owner(owner_id)  # a typo in the id must not read as "no match"
    file_sha256 = sha256_file(path)
    mesh = _read_analysis_mesh(path)
    key = load_asset_key(repo, asset.id)
    analysis = api.analyze(mesh, profile=key.profile)
    codeword = owner_codeword(key.secret, owner_id, key.n_bits)
    score = api.detect(analysis, key, {owner_id: codeword}, n_candidates=1)[owner_id]
    candidate = Candidate(asset.id, owner_id, score, verdict_for(score, settings.match_threshold))
    _audit(
        repo,
        ScanResult(path, file_sha256, candidate.verdict, [candidate], 1, 1),
        mode="verify",
    )
    return candidate


def _audit(repo: Repository, result: ScanResult, *, mode: str) -> None:
    """Append the scan to the audit log; a failing audit write must not hide the result."""
    best = result.best
    summary = result.to_dict()
    summary["mode"] = mode
    fap = best.score.false_alarm_probability if best is not None else None
    try:
        repo.record_scan(
            file_sha256=result.file_sha256,
            file_name=str(result.file),
            verdict=result.verdict,
            best_asset_id=best.asset_id if best is not None else None,
            best_owner_id=best.owner_id if best is not None else None,
            false_alarm_probability=fap if fap is None or math.isfinite(fap) else None,
            result=summary,
        )
    except RegistryError as exc:
        log.warning("could not record the scan of %s in the audit log: %s", result.file, exc)
