"""Colluder hypotheses: every owner of an asset scored both as the only source of a suspect and as
one of 2..``DEFAULT_COLLUDERS`` customers who averaged their copies.

An average of k copies reads about the mean of the k codewords in every bit, so each colluder's
single-owner agreement is diluted by the bits where the others outvote it (three colluders of 64
bits agree with each colluder on about 48 bits: too few for 1e-6). Scored on the reading less
what the other k - 1 most likely colluders explain, each colluder's own share is left
(bench/robustness/COLLUSION.md measures both).

Why the probability stays exact for an innocent owner: the residual it is compared with is a
function of the suspect and of the *other* owners' codewords only, and an innocent owner's
codeword is a uniform PRF output independent of both; the exact tail of
:mod:`meshmark.core.statistics` holds whoever the colluders are. The hypotheses are combined by
a weighted Bonferroni bound: the single-owner score gets ``SINGLE_SHARE`` of each candidate's
budget and the k = 2..K hypotheses share the rest equally, so every reported probability is an
upper bound on the chance that an innocent owner is named by any of them.

Why K = 4 by default: the target is averages of 2, 3 and 4 copies (docs/DESIGN.md). A colluder
score pays log10(2 (K - 1)) of -log10 p (K = 4: 0.78), a single leak's log10 2 = 0.30; K + 1
would cost every colluder score log10(K / (K - 1)) more and K + 1 residuals more a pose. With
fewer owners than K, K is the number of owners (k > owners repeats k = owners: the same test).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from meshmark.core.statistics import MatchScore, SoftBits, row_scores, score_many

DEFAULT_COLLUDERS = 4
SINGLE_SHARE = 0.5  # the single-owner score's share of a candidate's false-alarm budget


def hypotheses_for(n_owners: int, colluders: int) -> int:
    """The largest colluder count K actually tested among ``n_owners`` owners (1: none)."""
    return max(1, min(int(colluders), int(n_owners)))


def hypothesis_factor(tries: float, n_owners: int, colluders: int, k: int) -> float:
    """What a score under hypothesis ``k`` (1: the single owner) is multiplied by: ``tries``
    divided by the hypothesis's share of the budget."""
    top = hypotheses_for(n_owners, colluders)
    if top <= 1:
        return float(tries)
    if k <= 1:
        return tries / SINGLE_SHARE
    return tries * (top - 1) / (1.0 - SINGLE_SHARE)


def _signs(soft: SoftBits, expected: np.ndarray) -> np.ndarray:
    signs = np.where(expected, 1.0, -1.0)
    signs[:, soft.erased] = 0.0
    return signs


def residual(
    soft: SoftBits, expected: np.ndarray, others: list[int], signs: np.ndarray | None = None
) -> SoftBits:
    """The reading less what the owners ``others`` (rows of ``expected``) explain: ``z - gamma
    s_C``, s_C the sum of their codewords' signs and ``gamma`` >= 0 its least-squares weight in
    ``z`` (what :func:`owner_scores` compares an owner with under that hypothesis). ``signs``:
    every row's signs (0 where erased), if the caller made them."""
    expected = np.atleast_2d(np.asarray(expected, bool))
    if not others:
        return soft
    s_c = (_signs(soft, expected) if signs is None else signs)[others].sum(axis=0)
    norm = float(s_c @ s_c)
    gamma = max(float(soft.z @ s_c) / norm, 0.0) if norm > 0 else 0.0
    return SoftBits(soft.z - gamma * s_c, soft.erased, soft.carriers)


def _ranking(single: list[MatchScore]) -> list[int]:
    return sorted(range(len(single)), key=lambda i: (single[i].log10_false_alarm, i))


def colluder_groups(single: list[MatchScore], k: int) -> list[tuple[list[int], list[int]]]:
    """(owners, others) pairs: under hypothesis ``k`` each owner of ``owners`` is scored on the
    reading less ``others``, the ``k - 1`` other owners with the best single-owner scores. All
    owners outside the k - 1 best share one set, so a pose costs at most k residuals per k
    whatever the number of owners."""
    order = _ranking(single)
    head = order[: k - 1]
    groups = [([j for j in order if j not in head], head)] if len(order) > len(head) else []
    groups += [([j], [i for i in order[:k] if i != j]) for j in head]
    return [(owners, others) for owners, others in groups if owners]


def owner_scores(
    soft: SoftBits,
    expected: np.ndarray,
    owners: list[str],
    tries: int,
    colluders: int = DEFAULT_COLLUDERS,
) -> list[MatchScore]:
    """Every owner's score under one reading: with one hypothesis (``colluders`` <= 1, or one
    owner) its single-owner score corrected for ``tries``; otherwise the best of the
    single-owner score and of each k = 2..K colluder score, each corrected by
    :func:`hypothesis_factor`. A colluder score names the other owners it took out
    (``MatchScore.colluders``)."""
    expected = np.atleast_2d(np.asarray(expected, bool))
    top = hypotheses_for(len(expected), colluders)
    if top <= 1:
        return score_many(soft, expected, tries)
    single = score_many(soft, expected, 1)
    best = [_corrected(s, hypothesis_factor(tries, len(expected), colluders, 1)) for s in single]
    if bool(np.all(soft.erased)):
        # Nothing read (a suspect that fills no pose of the key's table): every residual is the
        # reading itself (no sign survives, so s_C = 0 and gamma = 0), scored as the single owner
        # was, and corrected by a factor at least the single score's: none can be lower.
        return best
    # Every residual of every k scored in one batch (the tails in one compiled pass), then
    # taken in the order the hypotheses are listed; a MatchScore is made only for a score
    # that replaces an owner's best (bitwise what _corrected and replace give).
    groups = [g for k in range(2, top + 1) for g in colluder_groups(single, k)]
    signs = _signs(soft, expected)
    rows_scored = row_scores(
        [(residual(soft, expected, others, signs), expected[rows]) for rows, others in groups], 1
    )
    shift = float(np.log10(max(hypothesis_factor(tries, len(expected), colluders, 2), 1.0)))
    for (rows, others), scored in zip(groups, rows_scored, strict=True):
        for i, j in enumerate(rows):
            log_p = min(float(scored.log_p[i]) + shift, 0.0)
            if log_p < best[j].log10_false_alarm:
                best[j] = scored.score(i, log_p, tuple(owners[o] for o in others))
    return best


def _corrected(s: MatchScore, factor: float) -> MatchScore:
    """``s`` with its probability multiplied by ``factor`` (capped at 1)."""
    log_p = min(s.log10_false_alarm + float(np.log10(max(factor, 1.0))), 0.0)
    return replace(s, false_alarm_probability=10.0**log_p, log10_false_alarm=log_p)
