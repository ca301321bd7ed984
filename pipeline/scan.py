"""The forensic use cases: blind scan across the registry, and verify of one (asset, owner) pair.

A scan reads the file once, welds it, computes its shape signature and, per embedding profile
among the shortlisted assets, one key-independent analysis. The ``shortlist_k`` assets nearest by
signature (plus any asset whose issued copy has exactly this file's hash) are tested: each key is
decrypted, every owner that was issued a copy of the asset becomes a candidate, and
``api.detect`` scores them all with the Bonferroni correction for the total number of
(asset, owner) pairs planned (the scan may stop at the first match: every probability already
counts the pairs it did not reach). So the cost is flat in the registry size (the shortlist) and the
reported probability is honest about how many candidates were looked at.

When that blind search names nobody, a second stage reads copies that were cut, moved, rescaled or
put in a scene (:mod:`meshmark.pipeline.registered`): the partial-match shortlist
(:mod:`meshmark.pipeline.shortlist`) names at most ``REGISTRATION_K`` assets by descriptor votes,
the suspect is registered to each one's sealed reference, and each alignment found is read in the
original's frame for every owner of the asset, ``MAX_ALIGNMENTS`` per shortlisted (asset, owner)
pair, planned before the first is read (``ScanContext.n_tests``).

The two stages share one false-alarm budget (a weighted Bonferroni bound over every test the scan
could run): when the registry holds a reference, so that the second stage can run, each stage
gets ``1 / STAGES`` of it, and each of its tests is corrected for ``STAGES`` times that stage's
count (:func:`stages_for`). The reported probability then bounds the whole scan's chance of
naming an innocent, whichever stage names them. Every scan is appended to the audit log.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from meshmark.core import api, robust
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.signature import shape_signature
from meshmark.core.statistics import MatchScore
from meshmark.db.errors import RegistryError
from meshmark.db.repository import Repository
from meshmark.pipeline import registered, shortlist
from meshmark.pipeline.config import Settings
from meshmark.pipeline.embed import load_asset_key
from meshmark.pipeline.files import sha256_file
from meshmark.plugins.cleaning import weld_and_clean
from meshmark.plugins.formats import read_mesh
from meshmark.plugins.formats.safety import read_limits, side_policy

log = logging.getLogger(__name__)

# The blind and the registration stage split the false-alarm budget evenly when both can run
# (the module docstring; docs/DESIGN.md, "The correction").
STAGES = 2


def stages_for(repo: Repository) -> int:
    """How many stages share the false-alarm budget of a scan of this registry: ``STAGES`` when
    it holds a reference (the registration stage may run), else 1. It depends on the registry,
    never on the suspect, so the split is fixed before any test is read."""
    return STAGES if repo.reference_stamp()[0] > 0 else 1

MATCH = "match"
NO_MATCH = "no_match"


@dataclass(frozen=True)
class Candidate:
    """The evidence for one (asset, owner) pair."""

    asset_id: str
    owner_id: str
    score: MatchScore
    verdict: str
    alignment: int | None = None  # read registered, in the asset's alignment number ...

    def to_dict(self) -> dict[str, Any]:
        """CANDIDATE of the public contract, plus ``log10_false_alarm``, ``registered`` and
        ``colluding_with``: the other owners whose share of an averaged copy was taken out
        before this one was compared (empty: scored as the file's only source)."""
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
            "registered": self.alignment is not None,
            "colluding_with": list(self.score.colluders),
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
    audit_id: int | None = None  # the audit log's entry (None if it could not be written)
    registration_tests: int = 0  # registration hypotheses planned (0: the stage did not run)
    tests: int = 0  # what a registered candidate's probability is corrected for
    named: list[Candidate] = field(default_factory=list)  # every match, best first
    stages: int = 1  # stages sharing the false-alarm budget (a blind test counts stages x)

    @property
    def collusion(self) -> bool:
        """More than one owner of one asset named: the file is an average of their copies."""
        return any(
            len({c.owner_id for c in self.named if c.asset_id == a}) > 1
            for a in {c.asset_id for c in self.named}
        )

    @property
    def best(self) -> Candidate | None:
        """The most significant candidate (lowest false-alarm probability)."""
        return self.candidates[0] if self.candidates else None

    def to_dict(self) -> dict[str, Any]:
        """``{"file", "verdict", "best", "candidates"}`` plus how much was tested, ``named``
        (every candidate at a match, best first: each its own false-alarm probability) and
        ``collusion`` (more than one owner of an asset named)."""
        best = self.best
        return {
            "file": str(self.file),
            "verdict": self.verdict,
            "best": best.to_dict() if best is not None else None,
            "candidates": [c.to_dict() for c in self.candidates],
            "assets_tested": self.assets_tested,
            "pairs_tested": self.pairs_tested,
            "skipped_assets": list(self.skipped_assets),
            "registration_tests": self.registration_tests,
            "tests": self.tests,
            "stages": self.stages,
            "named": [c.to_dict() for c in self.named],
            "collusion": self.collusion,
        }


def verdict_for(score: MatchScore, threshold: float) -> str:
    """``match`` iff the false-alarm probability is at most the threshold."""
    return MATCH if score.false_alarm_probability <= threshold else NO_MATCH


def _read_analysis_mesh(path: Path, settings: Settings) -> Mesh:
    with side_policy(asset_roots=settings.asset_roots, protected=(settings.home,)), \
            read_limits(max_vertices=settings.max_vertices, max_faces=settings.max_faces):
        document = read_mesh(path)
    return weld_and_clean(document.positions, document.faces).mesh


def _shortlist(repo: Repository, mesh: Mesh, file_sha256: str, k: int) -> list[str]:
    """Nearest assets by signature; an exact copy's asset is always included (and first)."""
    assets = repo.shortlist(shape_signature(mesh), k)
    exact = repo.find_issue_by_output_hash(file_sha256)
    if exact is not None:
        assets = [exact.asset_id] + [a for a in assets if a != exact.asset_id]
    return assets


@dataclass(frozen=True)
class ScanContext:
    """What a scan computed that an evidence report draws again from: the analysis mesh, its
    analyses per profile, and the arguments every candidate was scored with."""

    mesh: Mesh
    analyses: dict[str, Any]
    n_candidates: int
    stop_below: float | None
    # What the registration stage's probabilities are corrected for (its planned readings x
    # stages), and each registered hypothesis read, by (asset id, alignment number).
    n_tests: int = 0
    hypotheses: dict[tuple[str, int], registered.Hypothesis] = field(default_factory=dict)
    stages: int = 1  # how many stages share the budget: a blind test counts stages x its count

    @property
    def blind_candidates(self) -> int:
        """What a blind reading's ``n_candidates`` was: the pairs times the stages."""
        return self.n_candidates * self.stages


def scan_file(path: str | Path, *, settings: Settings, repo: Repository) -> ScanResult:
    """Search the registry blindly for the asset and owner ``path`` was marked for."""
    return scan_file_in_context(path, settings=settings, repo=repo)[0]


def scan_file_in_context(
    path: str | Path, *, settings: Settings, repo: Repository
) -> tuple[ScanResult, ScanContext]:
    """:func:`scan_file`, and what it computed (for :mod:`meshmark.pipeline.report`)."""
    with naming_the_file(path):
        return _scan_file(Path(path), settings=settings, repo=repo)


@contextmanager
def naming_the_file(path: str | Path) -> Iterator[None]:
    """Every error raised inside names ``path``: meshmark's own errors get it attached, any
    other (an arithmetic corner of a hostile mesh) becomes one MeshmarkError saying so."""
    try:
        yield
    except MeshmarkError as err:
        if err.path is None:
            err.with_path(str(path))
        raise
    except (ArithmeticError, ValueError, IndexError, TypeError, MemoryError,
            RecursionError) as exc:
        reason = " ".join(str(exc).split())
        raise MeshmarkError(
            f"internal error: {type(exc).__name__}{': ' + reason if reason else ''}", str(path)
        ) from exc


def _scan_file(
    path: Path, *, settings: Settings, repo: Repository
) -> tuple[ScanResult, ScanContext]:
    file_sha256 = sha256_file(path)
    mesh = _read_analysis_mesh(path, settings)
    asset_ids = _shortlist(repo, mesh, file_sha256, settings.shortlist_k)

    # Load the candidates first: the correction needs their total before any is scored. One
    # query each for the owners and the keys of the whole shortlist, not one per asset (see
    # bench/scan/RESULTS.md for what that costs).
    issued = repo.owners_of_assets(asset_ids)
    plan = [(asset_id, issued[asset_id]) for asset_id in asset_ids if asset_id in issued]
    n_candidates = sum(len(owners) for _, owners in plan)
    sealed = repo.sealed_keys(asset_id for asset_id, _ in plan)  # opened one by one, if tested

    stages = stages_for(repo)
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
                analyses[key.profile], key, codewords, n_candidates=n_candidates * stages,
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
    stage = _Stage()
    if stages > 1 and not any(c.verdict == MATCH for c in candidates):
        stage = _registration_stage(path, mesh, stages, settings=settings, repo=repo)
        candidates += stage.candidates
        skipped += [a for a in stage.skipped if a not in skipped]
    candidates.sort(key=lambda c: (c.score.log10_false_alarm, c.asset_id, c.owner_id))
    verdict = candidates[0].verdict if candidates else NO_MATCH
    result = ScanResult(
        file=path,
        file_sha256=file_sha256,
        verdict=verdict,
        candidates=candidates[: settings.report_candidates],
        assets_tested=tested + stage.tested,
        pairs_tested=n_candidates,
        skipped_assets=skipped,
        registration_tests=stage.planned,
        tests=stage.n_tests,
        named=_named(candidates),
        stages=stages,
    )
    result = replace(result, audit_id=_audit(repo, result, mode="scan"))
    best = result.best
    log.info(
        "scanned %s: %s (%d assets, %d pairs%s)", path, verdict, len(plan), n_candidates,
        f", best {best.asset_id}/{best.owner_id} log10 p {best.score.log10_false_alarm:.1f}"
        if best else "",
    )
    return result, ScanContext(
        mesh, analyses, n_candidates, settings.match_threshold, stage.n_tests, stage.hypotheses,
        stages,
    )


def _named(candidates: list[Candidate]) -> list[Candidate]:
    """Every (asset, owner) pair at a match, once (its best reading: ``candidates`` is sorted)."""
    named: dict[tuple[str, str], Candidate] = {}
    for c in candidates:
        if c.verdict == MATCH:
            named.setdefault((c.asset_id, c.owner_id), c)
    return list(named.values())


@dataclass
class _Stage:
    """What the registration stage read."""

    candidates: list[Candidate] = field(default_factory=list)
    hypotheses: dict[tuple[str, int], registered.Hypothesis] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    planned: int = 0
    n_tests: int = 0
    tested: int = 0


def _registration_stage(
    path: Path,
    mesh: Mesh,
    stages: int,
    *,
    settings: Settings,
    repo: Repository,
    only: tuple[str, str] | None = None,
) -> _Stage:
    """Shortlist by descriptors, register, read every owner in each alignment (see the module
    docstring); ``only`` (asset, owner): verify's one pair, the asset taken without shortlist.
    Called only where a reference exists (:func:`stages_for` > 1, or verify's asset has one)."""
    stage = _Stage()
    features = registered.describe(mesh)
    if features is None:
        return stage
    if only is not None:
        asset_ids = [only[0]]
        issued = {only[0]: [only[1]]}
    else:
        asset_ids = [a for a, _ in shortlist.shortlist(
            repo, features.descriptors, registered.REGISTRATION_K
        )]
        issued = repo.owners_of_assets(asset_ids)
    plan = [(a, issued[a]) for a in asset_ids if issued.get(a)]
    if not plan:
        return stage
    stage.planned = registered.MAX_ALIGNMENTS * sum(len(owners) for _, owners in plan)
    stage.n_tests = stages * stage.planned  # this stage's share of the budget: 1 / stages
    sealed_keys = repo.sealed_keys(a for a, _ in plan)
    sealed_references = repo.sealed_references(a for a, _ in plan)
    for asset_id, owners in plan:
        try:
            if asset_id not in sealed_references:
                raise RegistryError("no reference stored (run `meshmark assets reindex`)")
            if asset_id not in sealed_keys:
                raise RegistryError("no key stored")
            key = AssetKey.from_bytes(repo.open_key(sealed_keys[asset_id]))  # never log it
            if key.profile != robust.PROFILE:
                continue  # the paper profile does not read registered copies (issue 9 #5)
            found = registered.readings(
                asset_id, repo.open_reference(sealed_references[asset_id]), mesh, features
            )
            scored = owners if only is None else verify_owners(repo, asset_id, only[1])
            codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in scored}
            reads = []
            for h in found:  # until one names an owner: the rest are counted in n_tests anyway
                reads.append((h, robust.detect(h.analysis, key, codewords, stage.n_tests,
                                               in_original_frame=True)))  # fmt: skip
                if any(verdict_for(s, settings.match_threshold) == MATCH
                       for o, s in reads[-1][1].items() if o in owners):  # fmt: skip
                    break
        except (MeshmarkError, KeyError, ValueError) as exc:
            log.warning("skipped registering %s to asset %s: %s", path, asset_id,
                        exc if isinstance(exc, MeshmarkError) else type(exc).__name__)
            stage.skipped.append(asset_id)
            continue
        stage.tested += 1
        for hypothesis, scores in reads:
            stage.hypotheses[(asset_id, hypothesis.index)] = hypothesis
            stage.candidates += [
                Candidate(asset_id, owner, score, verdict_for(score, settings.match_threshold),
                          hypothesis.index)
                for owner, score in scores.items() if owner in owners
            ]
        if any(c.verdict == MATCH for c in stage.candidates):
            break  # every probability already counts the hypotheses not read
    return stage


def verify_file(
    path: str | Path,
    asset_id: str,
    owner_id: str,
    *,
    settings: Settings,
    repo: Repository,
) -> Candidate:
    """Test one (asset, owner) pair whatever the verdict (one candidate: no correction), the
    owner scored alone and as one of several colluders, as the scan scores it."""
    return verify_file_in_context(path, asset_id, owner_id, settings=settings, repo=repo)[0]


def verify_file_in_context(
    path: str | Path,
    asset_id: str,
    owner_id: str,
    *,
    settings: Settings,
    repo: Repository,
) -> tuple[Candidate, ScanResult, ScanContext]:
    """:func:`verify_file`, the one-candidate result it audited and what it computed."""
    with naming_the_file(path):
        return _verify_file(Path(path), asset_id, owner_id, settings=settings, repo=repo)


def _verify_file(
    path: Path, asset_id: str, owner_id: str, *, settings: Settings, repo: Repository
) -> tuple[Candidate, ScanResult, ScanContext]:
    asset = repo.get_asset(asset_id)
    repo.get_owner(owner_id)  # a typo in the id must not read as "no match"
    file_sha256 = sha256_file(path)
    mesh = _read_analysis_mesh(path, settings)
    key = load_asset_key(repo, asset.id)
    analysis = api.analyze(mesh, profile=key.profile)
    owners = verify_owners(repo, asset.id, owner_id)
    codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    # the pair's blind reading and its registered readings share the budget as a scan's do,
    # when the asset has a reference to register to (a fact of the registry, not the suspect)
    registrable = key.profile == robust.PROFILE and repo.has_reference(asset.id)
    stages = STAGES if registrable else 1
    score = api.detect(analysis, key, codewords, n_candidates=stages)[owner_id]
    candidate = Candidate(asset.id, owner_id, score, verdict_for(score, settings.match_threshold))
    stage = _Stage()
    if candidate.verdict != MATCH and registrable:
        # Not read blind: register the suspect to the asset's original (one pair: the
        # correction counts MAX_ALIGNMENTS registered readings, times the stages).
        stage = _registration_stage(
            path, mesh, stages, settings=settings, repo=repo, only=(asset.id, owner_id)
        )
        best = min(stage.candidates, key=lambda c: c.score.log10_false_alarm, default=None)
        if best is not None and best.score.log10_false_alarm < score.log10_false_alarm:
            candidate = best
    result = ScanResult(path, file_sha256, candidate.verdict, [candidate], 1, 1,
                        registration_tests=stage.planned, tests=stage.n_tests,
                        named=[candidate] if candidate.verdict == MATCH else [], stages=stages)
    result = replace(result, audit_id=_audit(repo, result, mode="verify"))
    return candidate, result, ScanContext(
        mesh, {key.profile: analysis}, 1, None, stage.n_tests, stage.hypotheses, stages
    )


def verify_owners(repo: Repository, asset_id: str, owner_id: str) -> list[str]:
    """The owners whose codewords verify passes: the tested owner first, then every other owner
    issued a copy of the asset, so the tested owner is also scored as one of several colluders
    the way the scan scores it (the others only explain part of the reading; the one pair tested
    is still ``owner_id``: :mod:`meshmark.core.robust.collusion`)."""
    others = repo.owners_of_assets([asset_id]).get(asset_id, [])
    return [owner_id] + sorted(o for o in set(others) if o != owner_id)


def _audit(repo: Repository, result: ScanResult, *, mode: str) -> int | None:
    """Append the scan to the audit log and return its id; a failing audit write must not hide
    the result (None)."""
    best = result.best
    summary = result.to_dict()
    summary["mode"] = mode
    fap = best.score.false_alarm_probability if best is not None else None
    try:
        return repo.record_scan(
            file_sha256=result.file_sha256,
            file_name=str(result.file),
            verdict=result.verdict,
            best_asset_id=best.asset_id if best is not None else None,
            best_owner_id=best.owner_id if best is not None else None,
            false_alarm_probability=fap if fap is None or math.isfinite(fap) else None,
            result=summary,
        ).id
    except RegistryError as exc:
        log.warning("could not record the scan of %s in the audit log: %s", result.file, exc)
        return None
