"""Informed reading: the key remembers what the unmarked original read in every cell.

The registry has the original when it makes an asset's key, and the key is encrypted at rest, so
it can carry each table cell's unmarked offset ``S0`` (the statistic of
:func:`meshmark.core.robust.cells.statistics` on the original in the stored pose; 4 bytes a
cell). The embedder moves each cell from ``S0`` to a target that depends only on ``S0``, the
cell's dither, the QIM step, the compensation and the cell's bit, so the reader knows both values
the mark could have put there:

    t_b = S0 + compensation * (nearest point of bit b's coset to S0 - S0),   b = 0, 1

and decides between them by a linear (Gaussian likelihood) test with no host interference and no
wrap-around: per cell ``x = S - (t0 + t1) / 2`` and ``delta = t1 - t0``; per bit the log-likelihood
ratio ``sum_c x_c delta_c / sigma_c^2`` over the bit's cells. Blind QIM reads the offset modulo the
step, so once the attack's spread nears a quarter step its vote decays like
``exp(-2 pi^2 sigma^2 / step^2)``; the linear test decays like ``1 / sigma`` and its cells add up
coherently, which is what lets a bit's many cells outvote noise of several steps.

``sigma_c`` is estimated from the suspect alone: ``sigma_c^2 = sigma^2 * reference / W_c`` (a
cell's offset is a mean over its surface, so its spread falls with its area), with ``sigma^2`` the
larger of two area-scaled estimates over the cells read: of ``x^2 - delta^2 / 4`` (the spread
beyond the two hypotheses: unbiased for Gaussian spread, the estimate under noise) and of the
squared distance to the nearer hypothesis (what an averaged copy shows: colluders who disagree
leave a cell between the two, which the first would call noiseless and read as a confident vote);
floored at a small fraction of the step (what the embedder's fixed-point rounds leave).

Simplification, cropping and smoothing move a few cells far from both hypotheses (a cut through a
cell, a collapsed feature) while the rest stay close: a Gaussian likelihood would let those few
decide their bits with the largest votes, and inflate sigma for every other cell (docs/DESIGN.md,
"Informed reading", gives the case that showed it). So each cell
is read under a mixture: the two hypotheses with weight 1 - ``OUTLIER``, and a component
``OUTLIER_WIDTH`` times as wide centred between them; a cell far from both has a log-likelihood
ratio near zero, as the blind reading's bounded cosine vote is. ``sigma^2`` starts from medians
and is re-estimated ``SIGMA_ROUNDS`` times weighting each cell by its probability of being an
inlier. Every quantity is the suspect's and the key's: no codeword enters.

False alarms: nothing here reads a codeword. ``z`` is a function of the suspect and the key's
table, dithers and original offsets; an owner's codeword is an independent keyed PRF of the owner
id, so for an unmarked model or one marked for somebody else each bit's sign agrees with it with
probability 1/2, independently, as for the blind reading: :mod:`meshmark.core.statistics`'s exact
tail still applies unchanged.
"""

from __future__ import annotations

import base64
import functools
from collections.abc import Callable

import numpy as np

OFFSETS_FIELD = "cell_offsets"  # key field: float32 S0 per table cell, base64
MODULATION_FIELD = "modulation"  # key field: how a cell's bit moves it (absent: QIM)
QIM = "qim"  # t_b: the nearest point of bit b's coset (every key before the field)
ANTIPODAL = "antipodal"  # t_b = S0 +- step / 4, the sign keyed per cell (schema 5)
MODULATIONS = (QIM, ANTIPODAL)
DEFAULT = ANTIPODAL  # what create_key writes unless asked (bench/robustness/ANTIPODAL_DEFAULT.md)
MODULATION_SCHEMA = 5  # params["schema"] of an antipodal key
BIAS_FIELD = "noise_bias"  # key field (schema 5): float32 per table cell, base64 (noise_bias)
BIAS_LEVEL = 0.015  # the bias is measured under Gaussian noise of this uniform level's variance
BIAS_PAIRS = 16  # antithetic noise pairs it is averaged over, at most (NOISE2.md, section 5)
# ... and at least one, within this many vertex-pairs (vertices x pairs): each pair is two
# statistics passes over the whole mesh, so a large mesh gets fewer (ANTIPODAL_DEFAULT.md)
BIAS_BUDGET = 1_000_000
BIAS_SEED = 2010  # their generator's seed (nothing secret: the noise is the original's)
# the bias is fitted only beyond this spread, in QIM steps (it grows as the noise's variance)
BIAS_MIN_SIGMA = 0.1
SIGMA_FLOOR = 0.02  # in QIM steps: the spread an unattacked copy still shows
CELL_CLIP = 4.0  # largest |log-likelihood ratio| one cell contributes
OUTLIER = 0.1  # prior share of cells the attack moved far from both hypotheses
OUTLIER_WIDTH = 8.0  # their spread, in units of the inliers'
SIGMA_ROUNDS = 3  # re-estimates of sigma with the outliers' responsibilities
TREND_START_ROUNDS = 4  # bisquare reweightings of the smoothing trend's starting fit
TREND_ROUNDS = 4  # EM rounds of the trend's coefficient
TREND_PENALTY = 0.5  # BIC: the trend fit must gain 0.5 log(cells) of log-likelihood
TREND_GAIN = 0.5  # and explain at least half the spread (see cell_llr)
# The fits are compared at each one's best spread: the log-likelihood's largest over sigma^2
# times these (the fitted sigma^2 weights the inliers only; see _profile_log_likelihood)
PROFILE_GRID = 2.0 ** np.arange(-2.0, 4.01, 0.5)
_GRID_COLUMN = PROFILE_GRID[:, None]
# np.sum of a 1-d array without its wrapper: the same reduction (pairwise), the same value
_SUM = np.add.reduce
Z_SCALE = 0.5  # z = LLR / 2: the clip of statistics.SOFT_WEIGHT_CLIP then sits at P(error) ~ 0.2 %
# The mixture's constant logs, made once (the same numpy scalars the expressions gave)
_LOG_HALF = np.log(0.5)
_LOG_INLIER = np.log1p(-OUTLIER)
_LOG_OUTLIER = np.log(OUTLIER / OUTLIER_WIDTH)


def offsets_param(S0: np.ndarray) -> dict:
    """The key field of the original's offsets (c,), in table order."""
    return {OFFSETS_FIELD: base64.b64encode(np.asarray(S0, "<f4").tobytes()).decode("ascii")}


def original_offsets(params: dict) -> np.ndarray | None:
    """(c,) float64 S0 of every table cell, or None for a key made before informed reading."""
    raw = params.get(OFFSETS_FIELD)
    if raw is None:
        return None
    return np.frombuffer(base64.b64decode(raw), "<f4").astype(np.float64)


def modulation_of(params: dict) -> str:
    """The key's modulation (``"qim"`` for a key without the field: every key before it)."""
    return str(params.get(MODULATION_FIELD, QIM))


def antipodal_signs(dither) -> np.ndarray:
    """(c,) +-1: the keyed direction in which bit 1 moves each cell of an antipodal key."""
    return np.where(np.asarray(dither) < 0.5, 1.0, -1.0)


def bias_pairs(n_vertices: int) -> int:
    """How many antithetic pairs :func:`noise_bias` averages on a mesh of ``n_vertices``:
    ``BIAS_PAIRS``, fewer where that would pass ``BIAS_BUDGET`` vertex-pairs, never none."""
    return int(min(BIAS_PAIRS, max(1, BIAS_BUDGET // max(int(n_vertices), 1))))


def noise_bias(
    V, faces, pose, cells, S0, pairs: int | None = None, seed: int = BIAS_SEED
) -> np.ndarray:
    """(c,) each cell's mean shift of its offset under i.i.d. vertex noise of ``BIAS_LEVEL``,
    on the original (world vertices ``V``), averaged over ``pairs`` antithetic pairs
    (:func:`bias_pairs` unless given), so that the reader (:func:`cell_llr`) can remove it; why
    noise shifts the statistic at all: bench/robustness/NOISE2.md, section 1."""
    from meshmark.core.robust.analysis import sample_area
    from meshmark.core.robust.cells import statistics

    V = np.asarray(V, np.float64)
    sigma = BIAS_LEVEL * float(np.linalg.norm(V - V.mean(axis=0), axis=1).mean()) / np.sqrt(3)
    if pairs is None:
        pairs = bias_pairs(len(V))
    rng = np.random.default_rng(seed)
    total = np.zeros(len(S0))
    for _ in range(pairs):
        xi = rng.standard_normal(V.shape) * sigma
        for sign in (1.0, -1.0):
            u = np.ascontiguousarray(pose.coordinates(V + sign * xi))
            total += statistics(u, faces, sample_area(u, faces), cells)[1] - S0
    return total / (2 * pairs)


def bias_param(bias: np.ndarray) -> dict:
    """The key field of :func:`noise_bias` (c,), in table order."""
    return {BIAS_FIELD: base64.b64encode(np.asarray(bias, "<f4").tobytes()).decode("ascii")}


def stored_bias(params: dict) -> np.ndarray | None:
    """(c,) the key's :func:`noise_bias`, or None for a key without it."""
    raw = params.get(BIAS_FIELD)
    if raw is None:
        return None
    return np.frombuffer(base64.b64decode(raw), "<f4").astype(np.float64)


def hypotheses(
    S0, dither, step: float, compensation: float, modulation: str = QIM
) -> tuple[np.ndarray, np.ndarray]:
    """(t0, t1): where the embedder puts each cell for bit 0 and for bit 1. QIM: the nearest
    point of the bit's coset, a ``compensation`` of the way; antipodal: ``S0 -+ s step / 4``
    (``s`` :func:`antipodal_signs`): the same distance between the two as QIM's at
    compensation 1, for a move of ``step / 4`` in every cell instead of a mean square of
    ``step^2 / 12`` (QIM spends 4/3 of the energy for it: bench/robustness/NOISE2.md)."""
    if modulation == ANTIPODAL:
        shift = 0.25 * step * antipodal_signs(dither)
        return S0 - shift, S0 + shift
    out = []
    for half in (0.0, 0.5):
        offset = (dither + half) * step
        nearest = offset + np.round((S0 - offset) / step) * step
        out.append(S0 + compensation * (nearest - S0))
    return out[0], out[1]


def cell_llr(
    S,
    W,
    S0,
    dither,
    params: dict,
    usable: np.ndarray,
    trend: Callable[[], np.ndarray] | None = None,
    extra: np.ndarray | None = None,
    base: tuple | None = None,
) -> np.ndarray:
    """(c,) each cell's log-likelihood ratio of bit 1 against bit 0 (0 where not ``usable``);
    :func:`trend_llr` says how, and whether ``trend`` was kept. ``extra``: (c,) a variance each
    cell's offset has beyond ``sigma^2 / area`` (:mod:`.quantisation`'s rounding to a grid), or
    None: read by :func:`extra_llr` (neither the noise bias nor ``trend`` is fitted then).
    ``base``: :func:`untrended` of these cells, if the caller has it (as :func:`trend_llr`)."""
    if extra is not None:
        return extra_llr(S, W, S0, dither, params, usable, extra)
    return trend_llr(S, W, S0, dither, params, usable, trend, base)[0]


def extra_llr(S, W, S0, dither, params: dict, usable: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """(c,) :func:`cell_llr` with each cell read at variance ``sigma^2 / area + extra``:
    ``sigma^2`` fitted as :func:`_fit` fits it, of the spread beyond ``extra`` (the moments
    less ``extra``, the responsibilities at the cells' whole variance)."""
    step = float(params["qim_step"])
    t0, t1 = hypotheses(S0, dither, step, float(params.get("compensation", 1.0)),
                        modulation_of(params))  # fmt: skip
    x = (S - 0.5 * (t0 + t1))[usable]
    half = 0.5 * (t1 - t0)[usable]
    reference = float(params["reference_cell_area"])
    area = np.minimum(W[usable], reference) / reference
    v = np.asarray(extra, np.float64)[usable]
    out = np.zeros(len(S))
    if len(x) == 0:
        return out
    floor = (SIGMA_FLOOR * step) ** 2
    terms = _terms(x, half)
    beyond = (terms[3] - half**2 - v) * area
    nearer = ((np.abs(x) - np.abs(half)) ** 2 - v) * area
    sigma2 = max(median(beyond) / 0.455, median(nearer) / 0.455, floor)
    for _ in range(SIGMA_ROUNDS):
        resp = _responsibilities(x, half, sigma2 / area + v, terms)[2]
        total = max(float(np.sum(resp)), 1e-12)
        sigma2 = max(
            float(np.sum(resp * beyond)) / total, float(np.sum(resp * nearer)) / total, floor
        )
    l0, l1, lo = _log_densities(x, half, sigma2 / area + v, terms)
    out[usable] = np.clip(np.logaddexp(l1, lo) - np.logaddexp(l0, lo), -CELL_CLIP, CELL_CLIP)
    return out


def trend_llr(
    S,
    W,
    S0,
    dither,
    params: dict,
    usable: np.ndarray,
    trend: Callable[[], np.ndarray] | None = None,
    base: tuple | None = None,
) -> tuple[np.ndarray, bool]:
    """((c,) each cell's log-likelihood ratio of bit 1 against bit 0 (0 where not ``usable``).

    ``trend()``: (c,) how far each cell's offset moves when the suspect is smoothed a little
    more (:func:`meshmark.core.robust.reading.smoothing_trend`; called only if it could pay).
    Smoothing shifts every cell by its host's curvature, which the key's offsets cannot know; a
    smoothed suspect moves again nearly in proportion, so the reader also fits
    ``x = alpha * trend + mark + noise`` (``alpha`` one number of the suspect's, fitted without
    any codeword) and keeps it if ``alpha`` > 0 (the suspect was smoothed: a negative multiple
    would model a roughening), it explains at least ``TREND_GAIN`` of the spread and gains more
    likelihood than BIC's penalty. Smoothing the suspect smooths the mark a little too (a fifth
    of it in 1024-bit cells), so a trend fitted to an unsmoothed copy's noise would take some of
    the mark with it: hence both conditions. The second value: whether the trend was kept.
    ``base``: :func:`untrended` of these cells (the same ``usable``), if the caller has it (a
    pose's ordinary and Taubin-trend readings share one); None: made here."""
    if base is None:
        base = _untrended(S, W, S0, dither, params, usable)
    llr, kept = _trend_llr(S, W, S0, dither, params, usable, trend, base)
    assert llr is not None
    return llr, kept


def _trend_llr(
    S, W, S0, dither, params: dict, usable: np.ndarray,
    trend: Callable[[], np.ndarray] | None, base: tuple | None, rejected: bool = True,
) -> tuple[np.ndarray | None, bool]:
    """:func:`trend_llr` from ``base`` (:func:`_untrended` of the same cells); without
    ``rejected``, (None, False) where the trend is not kept (the llr is then not computed).
    Each likelihood is computed only where its comparison is reached (``and`` stops at the
    first failed condition, so the verdicts are those of computing them all)."""
    out = np.zeros(len(S))
    if base is None:
        return out, False
    x, half, area, floor, sigma2, loglik = base
    kept = False
    if trend is not None and TREND_GAIN * sigma2 >= floor:  # else no fit could explain enough
        b = np.asarray(trend(), np.float64)[usable]
        if np.any(b != 0):
            alpha, sigma2_t, loglik_t = _trend_fit(x, half, area, floor, b)
            penalty = TREND_PENALTY * np.log(len(x))
            if alpha > 0 and sigma2_t <= TREND_GAIN * sigma2 and loglik_t() - penalty > loglik():
                x, sigma2, kept = x - alpha * b, sigma2_t, True
    if not (kept or rejected):
        return None, False
    l0, l1, lo = _log_densities(x, half, sigma2 / area)
    llr = np.logaddexp(l1, lo) - np.logaddexp(l0, lo)
    out[usable] = np.clip(llr, -CELL_CLIP, CELL_CLIP)
    return out, kept


def _untrended(S, W, S0, dither, params: dict, usable: np.ndarray) -> tuple | None:
    """(x, half, area, floor, sigma^2, log-likelihood as a callable) of the cells read before
    any smoothing trend: the untrended fit, with the stored noise bias's multiple where kept
    (see :func:`trend_llr`); None where no cell is usable."""
    step = float(params["qim_step"])
    t0, t1 = hypotheses(S0, dither, step, float(params.get("compensation", 1.0)),
                        modulation_of(params))  # fmt: skip
    x = (S - 0.5 * (t0 + t1))[usable]
    half = 0.5 * (t1 - t0)[usable]
    reference = float(params["reference_cell_area"])
    area = np.minimum(W[usable], reference) / reference  # 1 / relative variance
    base = None
    if len(x):
        floor = (SIGMA_FLOOR * step) ** 2
        sigma2 = _fit(x, half, area, floor, likelihood=False)[0]
        loglik = _lazy(functools.partial(_profile_log_likelihood, x, half, sigma2 / area))
        bias = stored_bias(params)  # the noise's mean shift (schema 5), its multiple fitted
        if (bias is not None and sigma2 >= (BIAS_MIN_SIGMA * step) ** 2
                and np.any(bias[usable] != 0)):  # fmt: skip
            alpha, sigma2_b, loglik_b = _trend_fit(x, half, area, floor, bias[usable])
            if alpha > 0 and loglik_b() - TREND_PENALTY * np.log(len(x)) > loglik():
                x, sigma2, loglik = x - alpha * bias[usable], sigma2_b, loglik_b
        base = (x, half, area, floor, sigma2, loglik)
    return base


def usable_cells(W, params: dict) -> np.ndarray:
    """(c,) which cells :func:`soft_bits` reads: those of at least ``min_cell_weight`` of the
    reference cell's area."""
    return float(params["reference_cell_area"]) * float(params["min_cell_weight"]) <= W


def untrended(S, W, S0, dither, params: dict) -> tuple | None:
    """The untrended fit of the cells :func:`soft_bits` reads (:func:`_untrended`; None where no
    cell is usable). A pose's ordinary reading and its Taubin-trend reading read the same cells,
    so the caller makes this once and hands it to both (``base``): the same values as each
    making its own."""
    return _untrended(S, W, S0, dither, params, usable_cells(W, params))


def _lazy(make: Callable[[], float]) -> Callable[[], float]:
    """``make``, called once, at the first call (a likelihood only some comparisons reach)."""
    done: list[float] = []

    def value() -> float:
        if not done:
            done.append(make())
        return done[0]

    return value


def _fit(
    x, half, area, floor: float, rounds: int = SIGMA_ROUNDS, likelihood: bool = True,
    terms: tuple[np.ndarray, ...] | None = None,
) -> tuple[float, float]:
    """(sigma^2, log-likelihood) of the mixture for the cells' ``x`` (see the module
    docstring); without ``likelihood`` the second is nan (not computed: the trend's inner
    fits use sigma^2 alone). ``terms``: :func:`_terms` of ``x``, if the caller has them."""
    terms = _terms(x, half) if terms is None else terms
    sigma2 = _sigma2(x, half, area, floor, rounds, terms)
    return sigma2, (_profile_log_likelihood(x, half, sigma2 / area, terms) if likelihood
                    else float("nan"))  # fmt: skip


def _sigma2(x, half, area, floor: float, rounds: int, terms: tuple[np.ndarray, ...]) -> float:
    """:func:`_fit`'s sigma^2."""
    beyond = (terms[3] - half**2) * area  # spread beyond the two hypotheses
    nearer = (np.abs(x) - np.abs(half)) ** 2 * area  # distance to the nearer one
    # robust start (medians of chi-square(1): 0.455), then responsibility-weighted means
    sigma2 = max(median(beyond) / 0.455, median(nearer) / 0.455, floor)
    t0, t1, to = terms[:3]
    for _ in range(rounds):  # _responsibilities' inlier probability, as it computes it
        var = sigma2 / area
        l0 = _LOG_INLIER - t0 / var
        l1 = _LOG_INLIER - t1 / var
        total = np.logaddexp(np.logaddexp(l0, l1) + _LOG_HALF,
                             _LOG_OUTLIER - to / (OUTLIER_WIDTH**2 * var))  # fmt: skip
        resp = np.exp(l0 + _LOG_HALF - total) + np.exp(l1 + _LOG_HALF - total)
        total = max(float(_SUM(resp)), 1e-12)
        sigma2 = max(float(_SUM(resp * beyond)) / total, float(_SUM(resp * nearer)) / total,
                     floor)  # fmt: skip
    return sigma2


def _fit_trend(x, half, area, floor: float, b) -> tuple[float, float, float]:
    """(alpha, sigma^2, log-likelihood) of the mixture for ``x - alpha * b``
    (:func:`_trend_fit`, its likelihood computed)."""
    alpha, sigma2, loglik = _trend_fit(x, half, area, floor, b)
    return alpha, sigma2, loglik()


def _trend_fit(x, half, area, floor: float, b) -> tuple[float, float, Callable[[], float]]:
    """(alpha, sigma^2, log-likelihood as a callable: computed at its first call) of the mixture
    for ``x - alpha * b``: ``alpha`` starts from a bisquare-weighted least-squares fit of ``x``
    on ``b`` (the mark's +-half and the outlier cells are its noise) and is refined by EM with
    the mixture's responsibilities. Each ``x - alpha * b`` and its :func:`_terms` are made
    once, for the fit of that alpha, the next round's responsibilities and (the last) the
    log-likelihood."""
    weight = area.copy()
    alpha = 0.0
    for _ in range(TREND_START_ROUNDS):
        wb = weight * b  # (weight * b) * x, as the expression weight * b * x computes it
        alpha = float(_SUM(wb * x) / max(float(_SUM(wb * b)), 1e-300))
        r = x - alpha * b
        scale = 1.4826 * median(np.abs(r - median(r))) + 1e-300
        weight = area * np.maximum(1.0 - (r / (4.685 * scale)) ** 2, 0.0) ** 2
        if not (weight > 0).any():
            weight = area.copy()
    r = x - alpha * b
    terms = _terms(r, half)
    sigma2 = _sigma2(r, half, area, floor, SIGMA_ROUNDS, terms)
    for _ in range(TREND_ROUNDS):
        p0, p1, inlier = _responsibilities(r, half, sigma2 / area, terms)
        w = area * (inlier + (1.0 - inlier) / OUTLIER_WIDTH**2)
        m = (p1 - p0) * half  # the mark's expected value in each cell
        wb = w * b
        alpha = float(_SUM(wb * (x - m)) / max(float(_SUM(wb * b)), 1e-300))
        r = x - alpha * b
        terms = _terms(r, half)
        sigma2 = _sigma2(r, half, area, floor, SIGMA_ROUNDS, terms)
    return alpha, sigma2, _lazy(functools.partial(_profile_log_likelihood, r, half,
                                                  sigma2 / area, terms))  # fmt: skip


def median(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a 1-d float64 array, bit for bit, without np.median's
    generic machinery (axis handling, ``mean``, the NaN check's warning): the same partition at
    the same indices, the middle value or the sum of the two middle values halved, each sum
    started at 0.0 (what ``mean`` of them computes), NaN if the array holds one. About 20 per
    pose read, so its call overhead was a visible share of a suspect that matches nothing
    (bench/scan/CRAWL_BLIND2.md)."""
    n = a.size
    if n == 0 or a.ndim != 1 or a.dtype != np.float64:
        return float(np.median(a))
    h = n // 2
    if n % 2:
        part = np.partition(a, [h, -1])
        value = 0.0 + part[h]  # mean's sum starts at 0.0: -0.0 comes out 0.0
    else:
        part = np.partition(a, [h - 1, h, -1])
        value = (0.0 + part[h - 1] + part[h]) / 2
    return float("nan") if np.isnan(part[-1]) else float(value)


def _responsibilities(
    x, half, var, terms: tuple[np.ndarray, ...] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each cell's probability of reading bit 0, bit 1 (both inliers) and of being an inlier."""
    l0, l1, lo = _log_densities(x, half, var, terms)
    total = np.logaddexp(np.logaddexp(l0, l1) + _LOG_HALF, lo)
    p0 = np.exp(l0 + _LOG_HALF - total)
    p1 = np.exp(l1 + _LOG_HALF - total)
    return p0, p1, p0 + p1


def _log_likelihood(x, half, var, terms: tuple[np.ndarray, ...] | None = None) -> float:
    """The mixture's log-likelihood of ``x`` with the normalisation (fits of different sigma
    compare)."""
    l0, l1, lo = _log_densities(x, half, var, terms)
    return float(np.sum(np.logaddexp(np.logaddexp(l0, l1) + _LOG_HALF, lo)
                        - 0.5 * np.log(2.0 * np.pi * var)))  # fmt: skip


def _profile_log_likelihood(x, half, var, terms: tuple[np.ndarray, ...] | None = None) -> float:
    """The mixture's log-likelihood at its best spread over ``PROFILE_GRID`` times ``var``: what
    cell_llr's BIC tests compare. The fitted sigma^2 is the inliers' (responsibility-weighted),
    so a fit that leaves most cells tight and a few far reads a smaller spread, at which those
    few cost more than the whole fit gains: at that spread a trend explaining 97 % of a smoothed
    copy's spread was rejected (bench/robustness/ANTIPODAL_DEFAULT.md, section 3)."""
    # every grid point in one (grid, cells) pass: the same elementwise values, and each row's
    # sum the same pairwise sum as _log_likelihood's (tests/test_blind_cost.py: bit for bit)
    t0, t1, to = (_terms(x, half) if terms is None else terms)[:3]
    v = _GRID_COLUMN * var
    total = np.logaddexp(np.logaddexp(_LOG_INLIER - t0 / v, _LOG_INLIER - t1 / v) + _LOG_HALF,
                         _LOG_OUTLIER - to / (OUTLIER_WIDTH**2 * v))  # fmt: skip
    return max(float(s) for s in np.sum(total - 0.5 * np.log(2.0 * np.pi * v), axis=1))


def _terms(x, half) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`_log_densities` computes of ``x`` whatever the variance: ``0.5 (x + half)^2``,
    ``0.5 (x - half)^2``, ``0.5 x^2``, and ``x^2``, each as it computed them (the same values):
    a fit reads one ``x`` at several variances."""
    x2 = x**2
    return 0.5 * (x + half) ** 2, 0.5 * (x - half) ** 2, 0.5 * x2, x2


def _log_densities(x, half, var, terms: tuple[np.ndarray, ...] | None = None):
    """Log densities of ``x`` under bit 0, bit 1 (weighted by 1 - OUTLIER) and the outlier
    component (weighted by OUTLIER, OUTLIER_WIDTH times as wide), up to a shared constant
    (``terms``: :func:`_terms` of ``x``, if the caller has them)."""
    t0, t1, to = (_terms(x, half) if terms is None else terms)[:3]
    l0 = _LOG_INLIER - t0 / var
    l1 = _LOG_INLIER - t1 / var
    lo = _LOG_OUTLIER - to / (OUTLIER_WIDTH**2 * var)
    return l0, l1, lo


def soft_bits(
    S, W, S0, dither, table_bits, params: dict, n_bits: int,
    trend: Callable[[], np.ndarray] | None = None, extra: np.ndarray | None = None,
    base: tuple | None = None,
):
    """Per-bit soft values for the statistics (``z`` = half the bit's log-likelihood ratio;
    ``extra``: :func:`cell_llr`'s; ``base``: :func:`untrended` of these cells, if the caller
    has it)."""
    usable = usable_cells(W, params)
    llr = cell_llr(S, W, S0, dither, params, usable, trend, extra, base)
    return _soft(llr, usable, table_bits, n_bits)


def trend_soft_bits(
    S, W, S0, dither, table_bits, params: dict, n_bits: int, trend: Callable[[], np.ndarray],
    base: tuple | None = None,
):
    """:func:`soft_bits` read with ``trend``, or None unless :func:`cell_llr` keeps that trend
    (the reading would then be the one without it: not a hypothesis of its own). ``base``:
    :func:`untrended` of these cells, as the pose's ordinary reading had it (the caller hands
    it over); None: made again, the same values."""
    usable = usable_cells(W, params)
    if base is None:
        base = _untrended(S, W, S0, dither, params, usable)
    llr, kept = _trend_llr(S, W, S0, dither, params, usable, trend, base, rejected=False)
    return _soft(llr, usable, table_bits, n_bits) if kept and llr is not None else None


def _soft(llr: np.ndarray, usable: np.ndarray, table_bits, n_bits: int):
    """The statistics' soft bits of the cells' ``llr``: half each bit's sum over its cells."""
    from meshmark.core.statistics import SoftBits

    z = Z_SCALE * np.bincount(table_bits, llr, n_bits)
    count = np.bincount(table_bits, usable.astype(np.float64), n_bits).astype(np.int64)
    present = count > 0
    return SoftBits(z=np.where(present, z, 0.0), erased=~present, carriers=count)
