"""The report's content: what a scan (or verify) found, gathered into plain values for the page.

Everything here comes from the scan's own result and the registry; the pictures and the null plot
are drawn from what the core's public functions return for the very candidate the scan scored
(``robust.read_cells``, ``statistics.null_distribution``), and the figures printed are the scan's.
No key material: only the key's profile, layout and length are named. In a no-match report no
customer is named (the registry's audit entry lists who was tested); in a match report the other
customers of the asset are shown by score only, not by name.
"""

from __future__ import annotations

import logging
import math
import platform
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from meshmark.core import api, robust
from meshmark.core.canonical import canonical_pose, vertex_weights
from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import owner_codeword
from meshmark.core.mesh import Mesh
from meshmark.core.robust.reading import trend_factors
from meshmark.core.statistics import NullDistribution, null_distribution
from meshmark.db.database import safe_url
from meshmark.db.repository import Repository
from meshmark.pipeline.config import Settings
from meshmark.pipeline.embed import load_asset_key
from meshmark.pipeline.files import sha256_file
from meshmark.pipeline.report import plots
from meshmark.pipeline.report.render import View, png_bytes, render
from meshmark.pipeline.scan import MATCH, Candidate, ScanContext, ScanResult, verify_owners
from meshmark.pipeline.version import meshmark_version
from meshmark.plugins.formats import read_mesh

log = logging.getLogger(__name__)

METHOD_REFERENCES = (
    "Kuo, Cheng, Wu, Chang, \u201cA Blind Robust Watermarking Scheme for 3D Triangular Mesh "
    "Models Using 3D Edge Vertex Detection\u201d, Asian Journal of Health and Information "
    "Sciences 4(1), 36\u201363, 2009: the scheme meshmark's marks descend from (keyed carriers "
    "voting per bit, blind extraction with a key computed from the original).",
    "meshmark's \u2018robust\u2019 profile: keyed lattice cells in the model's canonical pose "
    "(principal axes), each cell's surface offset quantised (QIM); the false-alarm probability "
    "is the exact tail of the confidence-weighted agreement under a uniform random code, "
    "multiplied by the number of candidates and poses tried (Bonferroni).",
    "Averaged copies: each customer is also scored as one of 2 to 4 customers who averaged "
    "their copies, the codes of the other most likely contributors taken out of the reading "
    "first; the single-customer and colluder hypotheses share each candidate's false-alarm "
    "budget (a weighted Bonferroni bound), so every probability printed bounds the chance of "
    "naming a customer whose copy was not used.",
)
UNREAD_GREY = np.array([0.90, 0.90, 0.90])
_SUPERSCRIPT = str.maketrans(
    "0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079\u207b"
)


@dataclass(frozen=True)
class Picture:
    """A figure of the page: PNG bytes, what it shows (``title``, ``caption``), its ``alt``."""

    title: str
    caption: str
    png: bytes
    alt: str
    group: str = ""  # pictures of one group sit side by side


@dataclass(frozen=True)
class Row:
    """One line of a table: ``label``, ``value`` and, for people, what it means."""

    label: str
    value: str
    note: str = ""


@dataclass(frozen=True)
class Evidence:
    """Everything the page says, in order."""

    title: str
    verdict: str
    sentence: str
    reasons: list[str]
    figures: list[Row]
    candidates: Sequence[tuple[str, ...]]
    candidates_note: str
    pictures: list[Picture]
    cell_map: bool
    custody: list[Row]
    checks: list[Row]
    meanings: list[Row]
    references: tuple[str, ...] = METHOD_REFERENCES
    generated_at: str = ""
    notes: list[str] = field(default_factory=list)
    colluders: list[Row] = field(default_factory=list)  # one per customer named, if several
    colluders_note: str = ""


def plain_probability(p: float, log10_p: float | None = None) -> str:
    """A probability for people: 0.034, 1 in 2,900, 3.2 \u00d7 10\u207b\u00b9\u2079."""
    log10_p = math.log10(p) if log10_p is None and p > 0 else log10_p
    if log10_p is None or not math.isfinite(log10_p):
        return "below 10\u207b\u00b3\u2070\u2070"
    if log10_p >= -2:
        return f"{10**log10_p:.2g}"
    exponent = math.floor(log10_p)
    mantissa = 10 ** (log10_p - exponent)
    if mantissa >= 9.95:
        mantissa, exponent = 1.0, exponent + 1
    return f"{mantissa:.1f} \u00d7 10" + str(exponent).translate(_SUPERSCRIPT)


def _date(value: datetime | None) -> str:
    return value.astimezone(UTC).strftime("%-d %B %Y") if value else "an unrecorded date"


def _stamp(value: datetime | None) -> str:
    return value.astimezone(UTC).strftime("%Y-%m-%d %H:%M:%S UTC") if value else "not recorded"


@dataclass(frozen=True)
class _Reading:
    """What the core read for the report's candidate (None parts: not available)."""

    null: NullDistribution | None
    cells: robust.CellReading | None
    tries: int
    hypotheses: float = 1.0  # what ``tries`` counts beyond candidates x poses (the hypothesis)
    trend: bool = False  # blind, and the key's poses were also read with the Taubin trend


def _scored_owners(candidate: Candidate, context: ScanContext, repo: Repository) -> list[str]:
    """The owners whose codewords the scan (or verify) scored ``candidate`` among, in its order.
    Verify (one pair) scores its owner with every other issued owner as possible accomplices
    (:func:`~meshmark.pipeline.scan.verify_owners`); re-reading it alone gave another score, so
    a verify report lost its null plot ("the report's reading ... differs")."""
    if context.n_candidates == 1:
        return verify_owners(repo, candidate.asset_id, candidate.owner_id)
    owners = repo.owners_of_assets([candidate.asset_id]).get(candidate.asset_id, [])
    return owners if candidate.owner_id in owners else [candidate.owner_id]


def _read_candidate(
    candidate: Candidate, context: ScanContext, repo: Repository
) -> tuple[_Reading, Any]:
    """The candidate's reading again, as the scan scored it, and its key (kept in memory only)."""
    key = load_asset_key(repo, candidate.asset_id)
    if candidate.alignment is not None:  # read registered: that alignment, the scan's count
        return _read_registered(candidate, context, repo, key), key
    analysis = context.analyses.get(key.profile)
    if analysis is None:
        analysis = api.analyze(context.mesh, profile=key.profile)
    owners = _scored_owners(candidate, context, repo)
    codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    expected = codewords[candidate.owner_id]
    if key.profile == robust.PROFILE:
        cells = robust.read_cells(
            analysis, key, codewords, candidate.owner_id, context.blind_candidates,
            context.stop_below,
        )
        if cells is None:
            assert isinstance(analysis, robust.RobustAnalysis)
            return _Reading(None, None, context.blind_candidates * robust.pose_count(analysis)), key
        null = null_distribution(cells.scored, expected, cells.tries)
        assert isinstance(analysis, robust.RobustAnalysis)
        poses = robust.pose_count(analysis)
        base = context.blind_candidates * poses
        trend = trend_factors(key, base, poses)[1] is not None
        return _Reading(null, cells, cells.tries, cells.tries / base, trend), key
    soft = api.extract(analysis, key)
    return _Reading(
        null_distribution(soft, expected, context.blind_candidates), None,
        context.blind_candidates,
    ), key


def _read_registered(
    candidate: Candidate, context: ScanContext, repo: Repository, key: Any
) -> _Reading:
    """A registered candidate read again in the alignment the scan read it in, corrected for
    the same ``context.n_tests`` (so the page's figures are the scan's)."""
    assert candidate.alignment is not None
    hypothesis = context.hypotheses[(candidate.asset_id, candidate.alignment)]
    owners = _scored_owners(candidate, context, repo)
    codewords = {o: owner_codeword(key.secret, o, key.n_bits) for o in owners}
    cells = robust.read_cells(
        hypothesis.analysis, key, codewords, candidate.owner_id, context.n_tests,
        in_original_frame=True,
    )
    if cells is None:
        return _Reading(None, None, context.n_tests)
    null = null_distribution(cells.scored, codewords[candidate.owner_id], cells.tries)
    return _Reading(null, cells, cells.tries, cells.tries / max(context.n_tests, 1))


def _rigid_own_pose(mesh: Mesh) -> np.ndarray:
    """The mesh turned onto its own principal axes, undistorted (a viewpoint from the mesh)."""
    try:
        pose = canonical_pose(mesh.vertices, vertex_weights(mesh))
    except MeshmarkError:
        return np.asarray(mesh.vertices, np.float64)
    R = pose.frame / np.linalg.norm(pose.frame, axis=1)[:, None]
    if np.linalg.det(R) < 0:  # principal axes signed by skew may be left-handed: never mirror
        R[2] *= -1.0
    return (mesh.vertices - pose.origin) @ R.T


def _drawable(path: Path) -> Mesh:
    """A file's triangles to draw. PLY and OBJ through MeshLab's loader (chosen when the PLY
    plugin read face lists one by one through plyfile: 41 of a report's 54 s at 164k vertices;
    the plugins' fast readers merged since may make this unnecessary, not re-measured), other
    formats through the format plugins."""
    if path.suffix.lower() in (".ply", ".obj"):
        import pymeshlab

        try:
            ms = pymeshlab.MeshSet()
            ms.load_new_mesh(str(path))
            m = ms.current_mesh()
            V = np.asarray(m.vertex_matrix(), np.float64)
            F = np.ascontiguousarray(m.face_matrix(), np.int64)
            if len(F):
                return Mesh.from_arrays(V, F)
        except pymeshlab.PyMeshLabException:
            pass
    document = read_mesh(path)
    return Mesh.from_arrays(document.positions, document.faces)


def _handedness(key) -> np.ndarray:
    """(3,) signs that make the key's canonical frame right-handed (a picture never mirrors)."""
    if key is None or key.profile != robust.PROFILE:
        return np.ones(3)
    frame = robust.stored_pose(key).frame
    return np.array([1.0, 1.0, -1.0 if np.linalg.det(frame) < 0 else 1.0])


def _reference(
    repo: Repository, candidate: Candidate, key
) -> tuple[Mesh | None, np.ndarray | None, str]:
    """The registered copy to draw beside the suspect: the candidate's issued copy, else any copy
    of the asset, whose file is still where it was written and still has its recorded hash;
    (mesh, its coordinates in the key's frame or None, a note)."""
    issues = repo.issues_for_asset(candidate.asset_id)
    issues.sort(key=lambda i: (i.owner_id != candidate.owner_id, -i.id))
    missing = "the registry keeps no copy of the original's geometry"
    for issue in issues:
        path = Path(issue.output_path) if issue.output_path else None
        if path is None or not path.is_file():
            continue
        try:
            if sha256_file(path) != issue.output_sha256:
                missing = f"the issued copy at {path} has changed since it was issued"
                continue
            mesh = _drawable(path)
        except MeshmarkError:
            continue
        if key.profile == robust.PROFILE:
            pose = robust.stored_pose(key)
            scale = 1.0 / np.linalg.norm(pose.frame, axis=1)
            coordinates = pose.coordinates(mesh.vertices) * scale * _handedness(key)
            return mesh, coordinates, "issued copy"
        return mesh, _rigid_own_pose(mesh), "issued copy"
    return None, None, missing + " and no issued copy's file is available to draw"


def _cell_colours(mesh: Mesh, cells: robust.CellReading) -> np.ndarray:
    """(m, 3) face colours: each vertex coloured by its cell's agreement (faded by how much of
    the cell was there; grey where no cell was read), averaged over the face's corners."""
    colours = np.tile(UNREAD_GREY, (len(mesh.vertices), 1))
    inside = cells.vertex_cell >= 0
    cell = cells.vertex_cell[inside]
    read = cells.reliability[cell] > 0
    colours[np.flatnonzero(inside)[read]] = plots.agreement_colours(
        cells.agreement[cell[read]], cells.reliability[cell[read]]
    )
    return colours[mesh.faces].mean(axis=1)


def _pictures(
    candidate: Candidate | None,
    reading: _Reading | None,
    key,
    context: ScanContext,
    repo: Repository,
    settings: Settings,
    matched: bool,
    labels: list[str],
    ranked: list[Candidate],
    notes: list[str],
) -> list[Picture]:
    mesh = context.mesh
    cells = reading.cells if reading is not None else None
    if cells is not None:
        suspect = cells.coordinates * cells.axis_scale * _handedness(key)
    else:
        suspect = _rigid_own_pose(mesh)
    pictures: list[Picture] = []
    reference: tuple[Mesh, np.ndarray] | None = None
    if candidate is not None and key is not None:
        ref_mesh, ref_coords, note = _reference(repo, candidate, key)
        if ref_mesh is not None and ref_coords is not None:
            reference = (ref_mesh, ref_coords)
        else:
            notes.append(f"No registered geometry is drawn beside the suspect: {note}.")
    view = View.fitting(suspect, *([reference[1]] if reference else []))
    side = (420, 360) if reference else (560, 420)
    pose_note = (
        f"read in pose \u2018{cells.pose}\u2019"
        if cells is not None
        else "on its own principal axes"
    )
    pictures.append(
        Picture(
            "The suspect file",
            f"{mesh.n_vertices:,} vertices, {mesh.n_faces:,} faces, {pose_note}.",
            png_bytes(render(suspect, mesh.faces, view, size=side)),
            "Rendering of the suspect model",
            group="models",
        )
    )
    if reference is not None and candidate is not None:
        ref_mesh, ref_coords = reference
        who = "the copy issued to this customer" if matched else "a copy issued of this asset"
        pictures.append(
            Picture(
                "The registered asset",
                f"{who} (asset {candidate.asset_id}), drawn from the same viewpoint, in the "
                "frame the asset's key recorded.",
                png_bytes(render(ref_coords, ref_mesh.faces, view, size=side)),
                "Rendering of the registered asset's issued copy",
                group="models",
            )
        )
    if cells is not None:
        whose = "this customer\u2019s" if matched else "the candidate\u2019s"
        read = cells.reliability > 0
        weight = float(np.sum(cells.reliability[read]))
        agree = float(np.sum((cells.reliability * (cells.agreement > 0))[read]))
        pictures.append(
            Picture(
                "Where the mark was read",
                f"{int(read.sum())} of the key's {len(read)} cells were read on this file; each "
                f"is coloured by how well it agreed with {whose} code (green agrees, red "
                "disagrees, grey: not read). "
                f"{agree / weight:.0%} of the read weight agrees."
                if weight > 0
                else "None of the key's cells could be read on this file.",
                png_bytes(
                    render(
                        suspect,
                        mesh.faces,
                        view,
                        size=(560, 420),
                        face_colours=_cell_colours(mesh, cells),
                    )
                ),
                "The suspect coloured by the agreement of each region with the code",
            )
        )
    if reading is not None and reading.null is not None and candidate is not None:
        pictures.append(
            Picture(
                "How an unrelated model would score",
                "The exact distribution of the agreement an unmarked model, or one marked for "
                "somebody else, reaches with this code (grey), the agreement this file reached "
                "(solid line) and the least agreement a match needs after the correction for every "
                "candidate and pose tried (dashed).",
                plots.null_plot(reading.null, settings.match_threshold, matched=matched),
                "Null distribution of the agreement with the observed value marked",
                group="chart",
            )
        )
    if labels:
        pictures.append(
            Picture(
                "The candidates side by side",
                "The evidence for every candidate the scan scored (longer bar: stronger); only a "
                "bar past the dashed threshold is a match.",
                plots.candidates_plot(
                    labels,
                    [c.score.log10_false_alarm for c in ranked],
                    settings.match_threshold,
                    0 if matched else None,
                ),
                "Bar chart of the candidates' evidence",
                group="chart",
            )
        )
    return pictures


def gather(
    result: ScanResult,
    context: ScanContext,
    *,
    mode: str,
    settings: Settings,
    repo: Repository,
    report_path: Path,
    signing_key_id: str,
) -> Evidence:
    """The report's content for ``result`` (a scan, or a verify's one candidate)."""
    now = datetime.now(UTC)
    best = result.best
    matched = result.verdict == MATCH and best is not None
    notes: list[str] = []
    reading, key = (None, None)
    if best is not None:
        try:
            reading, key = _read_candidate(best, context, repo)
        except MeshmarkError as exc:  # the figures stand on the scan's result alone
            notes.append(f"The candidate could not be read again for the pictures ({exc.reason}).")
        if reading is not None and reading.null is not None and reading.null.score != replace(
            best.score, colluders=()
        ):
            log.warning("the report's reading of %s differs from the scan's score", result.file)
            notes.append("The re-read for the null plot differs from the scan; plot left out.")
            reading = _Reading(None, reading.cells, reading.tries)
    asset = repo.get_asset(best.asset_id) if best is not None else None
    owner = repo.get_owner(best.owner_id) if matched and best is not None else None
    issue = None
    if best is not None:
        mine = [i for i in repo.issues_for_asset(best.asset_id) if i.owner_id == best.owner_id]
        issue = mine[-1] if mine else None

    ranked = list(result.candidates)
    named = [c for c in result.named if c.asset_id == best.asset_id] if matched and best else []
    named_ids = {c.owner_id for c in named}
    labels = []
    for i, c in enumerate(ranked):
        if matched and (i == 0 or (c.owner_id in named_ids and c in named)):
            labels.append(f"{c.owner_id} (asset {c.asset_id})")
        elif matched and best is not None and c.asset_id == best.asset_id:
            labels.append(f"another customer #{i} of this asset")
        else:
            labels.append(f"candidate #{i + 1} (asset {c.asset_id})")

    threshold = settings.match_threshold
    colluders: list[Row] = []
    if matched:
        assert owner is not None and asset is not None and best is not None
        who = f"customer {owner.name} ({owner.id})" if owner.name else f"customer {owner.id}"
        issued_on = _date(issue.issued_at if issue else None)
        p = plain_probability(best.score.false_alarm_probability, best.score.log10_false_alarm)
        people = {c.owner_id: repo.get_owner(c.owner_id) for c in named}
        if len(named_ids) > 1:
            sentence = (
                f"This file is an average (a blend) of copies of asset {asset.name or asset.id} "
                f"({asset.id}): it carries the marks issued to {len(named_ids)} customers, "
                "each named on its own evidence: "
                + "; ".join(
                    f"{_who(people[c.owner_id])} (probability that this is a false accusation: "
                    + plain_probability(c.score.false_alarm_probability,
                                        c.score.log10_false_alarm)  # fmt: skip
                    + ")"
                    for c in named
                )
                + "."
            )
        else:
            sentence = (
                f"This file carries the mark issued to {who} with asset "
                f"{asset.name or asset.id} ({asset.id}) on {issued_on}; "
                f"an unrelated model would agree this well with probability {p}."
            )
        if len(named_ids) > 1 or any(c.score.colluders for c in named):
            colluders = [_implicated(c, people[c.owner_id], named_ids) for c in named]
        reasons: list[str] = []
    else:
        sentence = (
            "No match: no customer's mark was found in this file, and no customer is accused."
        )
        reasons = _no_match_reasons(result, best, threshold)

    figures = _figures(result, best, reading, threshold, mode)
    if colluders and owner is not None:
        figures.insert(0, Row("Figures for", _who(owner), "the strongest evidence of the "
                              "customers named; each one's is in the table above"))  # fmt: skip
    custody = _custody(
        result, context, best, asset, owner, issue, key, settings, mode, now, signing_key_id
    )
    for c in named[1:]:  # the other customers named: who, and what they were issued
        copies = [i for i in repo.issues_for_asset(c.asset_id) if i.owner_id == c.owner_id]
        custody.append(Row("Also named", _who(repo.get_owner(c.owner_id))))
        if copies:
            custody.append(Row("Their issued copy SHA-256", copies[-1].output_sha256,
                               f"issued {_stamp(copies[-1].issued_at)}"))  # fmt: skip
    pictures = _pictures(
        best, reading, key, context, repo, settings, matched, labels, ranked, notes
    )
    candidates = [
        (
            labels[i],
            c.asset_id,
            f"{c.score.bits_agree} / {c.score.bits_total}",
            str(c.score.erasures),
            plain_probability(c.score.false_alarm_probability, c.score.log10_false_alarm),
            "match" if c.verdict == MATCH else "no match",
        )
        for i, c in enumerate(ranked)
    ]
    return Evidence(
        title="meshmark evidence report: " + ("match" if matched else "no match"),
        verdict=MATCH if matched else "no_match",
        sentence=sentence,
        reasons=reasons,
        figures=figures,
        candidates=candidates,
        candidates_note=(
            "Customers other than those named are shown by their scores only."
            if matched
            else "No customer is named in a report without a match; audit entry "
            f"{result.audit_id if result.audit_id is not None else '(not recorded)'} of the "
            "registry lists the candidates tested."
        ),
        pictures=pictures,
        cell_map=reading is not None and reading.cells is not None,
        custody=custody,
        checks=_checks(result, best, mode, report_path, signing_key_id),
        meanings=_meanings(),
        generated_at=_stamp(now),
        notes=notes,
        colluders=colluders,
        colluders_note=COLLUDERS_NOTE if colluders else "",
    )


COLLUDERS_NOTE = (
    "Customers who average their copies weaken each copy's mark, so the scan also tests, for "
    "every customer of the asset, whether the file is an average of their copy and up to three "
    "others: it takes out of what was read the codes of the other customers that fit best, and "
    "compares what is left with this customer's code. A customer whose copy was not used gains "
    "nothing from this: their code is unrelated both to the file and to the others' codes, so "
    "the probability given for each customer is computed exactly as for a single leaked copy, "
    "then multiplied by every candidate, pose and hypothesis tried."
)


def _who(owner) -> str:
    return f"customer {owner.name} ({owner.id})" if owner.name else f"customer {owner.id}"


def _implicated(c: Candidate, owner, named_ids: set[str]) -> Row:
    """Why one named customer is implicated, for people."""
    s = c.score
    p = plain_probability(s.false_alarm_probability, s.log10_false_alarm)
    known = [o for o in s.colluders if o in named_ids]
    unknown = len(s.colluders) - len(known)
    if not s.colluders:
        why = (
            f"What was read agrees with this customer's code on {s.bits_agree} of "
            f"{s.bits_total} bits as it is (chance agrees on about half)."
        )
    else:
        parts = []
        if known:
            plural = "s" if len(known) > 1 else ""
            parts.append(f"the code{plural} of customer{plural} {' and '.join(known)}")
        if unknown:
            parts.append(f"the code(s) of {unknown} other customer(s) of this asset, not "
                         "accused here")  # fmt: skip
        whose = " and ".join(parts)
        why = (
            f"Scored as one of {len(s.colluders) + 1} customers who averaged their copies: "
            f"once the share of {whose} is taken out of what was read, what is left agrees "
            f"with this customer's code on {s.bits_agree} of {s.bits_total} bits (chance "
            "agrees on about half)."
        )
    return Row(
        _who(owner)[0].upper() + _who(owner)[1:],
        p,
        why + f" A customer whose copy was not in the file would score this well with "
        f"probability {p}: the chance that naming this customer is a false accusation.",
    )


def _no_match_reasons(result: ScanResult, best: Candidate | None, threshold: float) -> list[str]:
    reasons = []
    if best is None:
        if result.assets_tested == 0 and result.pairs_tested == 0:
            reasons.append(
                "No registered asset that has been issued to a customer is close "
                "enough in shape to this file to be tested."
            )
        else:
            reasons.append("No candidate could be scored.")
    else:
        s = best.score
        p = plain_probability(s.false_alarm_probability, s.log10_false_alarm)
        if s.bits_total == 0:
            reasons.append(
                f"The best candidate (asset {best.asset_id}) has nothing to compare: none of its "
                "key's cells is filled by this file as by the original (a different model, or "
                f"too little of it). Its false-alarm probability is {p}, not below the match "
                f"threshold {threshold:g}."
            )
        else:
            reasons.append(
                f"The best candidate (asset {best.asset_id}) agrees on {s.bits_agree} of the "
                f"{s.bits_total} bits read ({s.erasures} erased): an unrelated model would agree "
                f"this well with probability {p}, which is not below the match threshold "
                f"{threshold:g}."
            )
    reasons.append(
        f"{result.pairs_tested} (asset, customer) pair(s) of {result.assets_tested} "
        "asset(s) were tested."
    )
    if result.skipped_assets:
        reasons.append(
            f"{len(result.skipped_assets)} asset(s) could not be tested with this "
            "meshmark: " + ", ".join(result.skipped_assets) + "."
        )
    return reasons


def _trend_share(reading, poses: float) -> str:
    """What the Taubin-trend hypothesis (core.robust.reading.trend_factors) adds to the
    correction's explanation of a blind reading ('' if the key has none)."""
    if reading is None or reading.cells is None:
        return ""
    if not reading.trend:
        return ""
    n = round(poses)
    won = ("this reading is the Taubin one" if reading.cells.taubin
           else "this reading is an ordinary one")  # fmt: skip
    return (
        "; each pose is also read assuming Taubin smoothing, and those readings together count "
        f"as one more pose: an ordinary reading keeps 1/{n + 1} of the budget, a Taubin one "
        f"1/{n * (n + 1)} ({won})"
    )


def _figures(result, best, reading, threshold, mode) -> list[Row]:
    if best is None:
        return [
            Row("Candidates tested", str(result.pairs_tested)),
            Row("Match threshold", f"{threshold:g}"),
        ]
    s = best.score
    tries = reading.tries if reading is not None else (
        result.tests if best.alignment is not None else result.pairs_tested * result.stages
    )
    share = reading.hypotheses if reading is not None else 1.0
    base = tries / share
    poses = base / max(result.pairs_tested * result.stages, 1)  # a blind reading's poses
    return [
        Row(
            "Bits compared",
            str(s.bits_total),
            "bits of the code that could be read on this file and compared",
        ),
        Row(
            "Bits agreeing",
            f"{s.bits_agree} ({s.bit_accuracy:.1%})",
            "an unrelated model agrees on about half, by chance",
        ),
        Row("Bits erased", str(s.erasures), "bits with nothing left of their carriers"),
        Row(
            "False-alarm probability",
            plain_probability(s.false_alarm_probability, s.log10_false_alarm),
            "the chance that a model not marked for this customer agrees this well, already "
            "multiplied by the number of tries below",
        ),
        Row(
            "Corrected for",
            f"{round(base)} tries: {result.registration_tests} registration hypotheses (up to "
            "the alignments read per asset \u00d7 its customers) \u00d7 "
            f"{result.stages}, for the registration's share of the budget"
            + (f", \u00d7 {share:g} for the hypotheses = {tries}" if share != 1 else ""),
            "every registration of the suspect to a registered original the " + mode
            + " could have tried; the blind search (every (asset, customer) pair and reading "
            "pose) has the rest of the budget, so the figure covers the whole " + mode,
        )
        if best.alignment is not None
        else Row(
            "Corrected for",
            f"{result.pairs_tested} candidate(s)"
            + (f" \u00d7 {round(poses)} pose(s)" if round(poses) != 1 else "")
            + (f" \u00d7 {result.stages} stages" if result.stages != 1 else "")
            + (f" \u00d7 {share:g} for the hypotheses" if share != 1 else "")
            + (f" = {tries} tries" if tries != result.pairs_tested else ""),
            "every (asset, customer) pair and reading pose the " + mode + " could have tried"
            + (
                "; the registration of the suspect to registered originals has the other "
                f"{result.stages - 1}/{result.stages} of the budget"
                if result.stages != 1
                else ""
            )
            + (
                ", over the share of the budget of the hypothesis that won: half for \u2018a "
                "copy leaked by this customer alone\u2019, the other half split between "
                "\u2018one of 2, 3 or 4 customers who averaged their copies\u2019"
                if share != 1
                else ""
            )
            + _trend_share(reading, poses),
        ),
        Row(
            "Match threshold",
            f"{threshold:g}",
            "a match is declared only when the false-alarm probability is at most this",
        ),
    ]


def _custody(
    result, context, best, asset, owner, issue, key, settings, mode, now, signing_key_id
) -> list[Row]:
    mesh = context.mesh
    size = Path(result.file).stat().st_size if Path(result.file).is_file() else None
    rows = [
        Row("Suspect file", str(result.file)),
        Row("Suspect SHA-256", result.file_sha256),
        Row("Suspect size", f"{size:,} bytes" if size is not None else "not available"),
        Row(
            "Suspect geometry",
            f"{mesh.n_vertices:,} vertices, {mesh.n_faces:,} faces "
            "(after welding seams and cleaning)",
        ),
    ]
    if asset is not None:
        rows += [
            Row("Asset", f"{asset.name or '(unnamed)'} ({asset.id})"),
            Row("Original SHA-256", asset.source_sha256, "the source file the store registered"),
            Row("Asset registered", _stamp(asset.created_at)),
        ]
    if issue is not None and owner is not None:
        version = issue.params.get("meshmark_version")
        rows += [
            Row("Customer", f"{owner.name or '(no name)'} ({owner.id})"),
            Row(
                "Issued copy SHA-256",
                issue.output_sha256,
                "identical to the suspect's hash only if the file was leaked unmodified",
            ),
            Row("Issued", _stamp(issue.issued_at)),
            Row(
                "Issued by",
                f"meshmark {version}"
                if version
                else "meshmark (version not recorded: issued before meshmark recorded it)",
            ),
        ]
    if key is not None:
        layout = key.params.get("version")
        rows.append(
            Row(
                "Key profile",
                f"{key.profile}"
                + (f", layout {layout}" if layout else "")
                + f", {key.n_bits} bits",
            )
        )
    rows += [
        Row("Scan", f"meshmark {mode}, {_stamp(now)}"),
        Row(
            "Scanned on",
            f"{socket.gethostname()} ({platform.system()} {platform.machine()}, "
            f"Python {platform.python_version()})",
        ),
        Row("Scanned by", f"meshmark {meshmark_version()}"),
        Row("Registry", safe_url(settings.db_url)),
        Row(
            "Audit entry",
            str(result.audit_id)
            if result.audit_id is not None
            else "not recorded (the audit log could not be written)",
        ),
        Row(
            "Report signed by",
            f"Ed25519 key {signing_key_id}",
            "compare with the fingerprint `meshmark report public-key` prints",
        ),
    ]
    return rows


def _checks(result, best, mode, report_path: Path, signing_key_id: str) -> list[Row]:
    name = Path(result.file).name
    if mode == "verify" and best is not None:
        rerun = f"meshmark verify {name} --asset {best.asset_id} --owner <customer id> --json"
    else:
        rerun = f"meshmark scan {name} --json"
    report = report_path.name
    return [
        Row("Is it the same file?", f"sha256sum {name}", "must print the suspect SHA-256 above"),
        Row(
            "Re-run the scan", rerun, "on the store's registry: prints the same verdict and figures"
        ),
        Row(
            "Was this report altered?",
            f"meshmark report verify {report}",
            "exit 0 and \u201cvalid\u201d if every byte is as signed",
        ),
        Row(
            "Without meshmark",
            f"head -n -1 {report} > signed.bin; tail -n 1 {report} | "
            "sed 's/.*sig=\\([^ ]*\\).*/\\1/' | base64 -d > sig.bin; openssl pkeyutl -verify "
            "-pubin -inkey meshmark-report.pub.pem -rawin -in signed.bin -sigfile sig.bin",
            f"with the public key the store exports (fingerprint {signing_key_id})",
        ),
    ]


def _meanings() -> list[Row]:
    return [
        Row(
            "The mark",
            "",
            "Every copy the store sells carries an invisible pattern of tiny shifts of its "
            "surface, different for each customer. Nothing is added to the file: only vertex "
            "positions move, by far less than the model's detail.",
        ),
        Row(
            "Bits",
            "",
            "The pattern spells a code of 64 or more bits per customer, each written in several "
            "places of the surface. Reading a leaked file recovers as many bits as survived.",
        ),
        Row(
            "Agreement",
            "",
            "The scan compares what it read with each candidate customer's code. A file not "
            "marked for that customer agrees on about half the bits, like coin flips.",
        ),
        Row(
            "False-alarm probability",
            "",
            "How likely a file not marked for that customer would agree at least this well, "
            "computed exactly, then multiplied by every candidate and pose tried. A match "
            "needs it below the threshold; a tiny number means chance cannot explain it.",
        ),
        Row(
            "Erased bits",
            "",
            "Bits whose places on the surface are gone (cut off, or too damaged): they count "
            "neither for nor against.",
        ),
    ]
