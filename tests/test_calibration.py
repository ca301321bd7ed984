"""Calibration of the reported false-alarm probability on thousands of innocent draws.

An innocent draw is a candidate the model was not marked for: a wrong owner's codeword on a copy
marked for somebody else, any codeword on the unmarked original or on other unmarked meshes, or
the right owner under a different asset secret. For such draws the reported probability must be a
valid p-value: P(p <= level) <= level for every level, and no draw may reach the match threshold.

Draws are cheap because the costly part is computed once: one analysis per mesh, one key.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy.stats import binom

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.keys import AssetKey
from meshmark.core.mesh import Mesh
from meshmark.core.robust import informed
from meshmark.plugins.cleaning import weld_and_clean
from meshmark.testing.shapes import blob

MATCH_THRESHOLD = 1e-6
LEVELS = (1e-1, 1e-2, 1e-3)
# A correct (valid, possibly conservative) p-value puts at most Binomial(N, level) draws at or
# below `level`. We fail only above that distribution's 1 - 1e-4 quantile: the binomial sampling
# margin, so a correct implementation fails a given level with probability below 1e-4.
MARGIN_QUANTILE = 1 - 1e-4
N_WRONG_OWNERS = 1200
N_UNMARKED_ORIGINAL = 600
N_PER_UNMARKED_MESH = 200
UNMARKED_SEEDS = (101, 102, 103, 104, 105)
N_OTHER_SECRETS = 40
GATED = "other unmarked meshes, poses skipped by the fill record"


def analysis_of(mesh: Mesh):
    return api.analyze(weld_and_clean(mesh.vertices, mesh.faces).mesh)


def random_codewords(rng: np.random.Generator, n: int, n_bits: int, prefix: str):
    return {f"{prefix}{i}": rng.random(n_bits) < 0.5 for i in range(n)}


@pytest.fixture(scope="module")
def innocent_probabilities() -> dict[str, np.ndarray]:
    """False-alarm probabilities of every innocent draw, by kind (n_candidates = 1 each)."""
    rng = np.random.default_rng(20240601)
    original = blob(subdivisions=4)
    original_analysis = analysis_of(original)
    key = api.create_key(original_analysis)
    # the draws are of the default key generation (antipodal since session 11)
    assert informed.modulation_of(key.params) == informed.DEFAULT == informed.ANTIPODAL
    marked_vertices = api.embed(
        original_analysis, key, owner_codeword(key.secret, "alice", key.n_bits)
    ).vertices
    marked_analysis = api.analyze(
        Mesh.from_arrays(marked_vertices, original_analysis.mesh.faces)
    )
    # sanity: the mark is there for alice, so the draws below are innocent for a reason
    alice = api.detect(
        marked_analysis, key, {"alice": owner_codeword(key.secret, "alice", key.n_bits)}
    )["alice"]
    assert alice.false_alarm_probability <= MATCH_THRESHOLD

    def probabilities(analysis, asset_key, codewords) -> np.ndarray:
        scores = api.detect(analysis, asset_key, codewords, n_candidates=1)
        return np.array([s.false_alarm_probability for s in scores.values()])

    # A key's fill record lets detect skip the poses that do not fill its table (on a mesh the
    # key was not made for, usually all of them: p = 1). Without it every pose is read, as for
    # keys issued before the record: the draws below are taken that way, so they test the
    # statistics of real readings, not the skipping.
    reads_all = AssetKey(key.secret, key.profile, key.n_bits,
                         {k: v for k, v in key.params.items()
                          if not k.startswith("filled_") and k != "schema"})  # fmt: skip

    draws = {
        "wrong owner on a marked copy": probabilities(
            marked_analysis, key, random_codewords(rng, N_WRONG_OWNERS, key.n_bits, "w")
        ),
        "unmarked original": probabilities(
            original_analysis, key, random_codewords(rng, N_UNMARKED_ORIGINAL, key.n_bits, "u")
        ),
        "other unmarked meshes": np.concatenate([
            probabilities(
                analysis_of(blob(subdivisions=4, seed=seed)), reads_all,
                random_codewords(rng, N_PER_UNMARKED_MESH, key.n_bits, f"s{seed}-"),
            )
            for seed in UNMARKED_SEEDS
        ]),
    }
    other = []
    for _ in range(N_OTHER_SECRETS):
        # same synchronisation data, another secret: what a differently keyed registry reads
        other_key = AssetKey(AssetKey.new_secret(), key.profile, key.n_bits, reads_all.params)
        other.append(probabilities(
            marked_analysis, other_key,
            {o: owner_codeword(other_key.secret, o, key.n_bits) for o in ("alice", "bob")},
        ))
    draws["right owner under another secret"] = np.concatenate(other)
    gated = [probabilities(analysis_of(blob(subdivisions=4, seed=seed)), key,
                           random_codewords(rng, 20, key.n_bits, f"g{seed}-"))
             for seed in UNMARKED_SEEDS]  # fmt: skip
    draws[GATED] = np.concatenate(gated)
    return draws


def test_the_levels_are_tested_on_at_least_1000_real_readings(innocent_probabilities) -> None:
    """The rate tests below have power only over draws that read something: the fill record
    skips most poses of a mesh the key was not made for (p = 1 by construction), so that kind is
    not counted; and a detector that reported p = 1 for every reading would pass the rate tests,
    so the real readings must reach below 1 (hundreds of them do)."""
    real = np.concatenate([p for kind, p in innocent_probabilities.items() if kind != GATED])
    assert len(real) >= 1000
    assert np.count_nonzero(real < 1.0) >= 100


def test_no_innocent_draw_matches_at_1e_6(innocent_probabilities) -> None:
    for kind, p in innocent_probabilities.items():
        assert p.min() > MATCH_THRESHOLD, kind


@pytest.mark.parametrize("level", LEVELS)
def test_empirical_rate_of_each_level_is_not_above_the_level(
    innocent_probabilities, level: float
) -> None:
    p = np.concatenate(list(innocent_probabilities.values()))
    count = int(np.count_nonzero(p <= level))
    allowed = int(binom.ppf(MARGIN_QUANTILE, len(p), level))
    assert count <= allowed, (
        f"{count} of {len(p)} innocent draws at p <= {level} "
        f"(rate {count / len(p):.4f}, allowed up to {allowed} by the binomial margin)"
    )


@pytest.mark.parametrize("level", LEVELS[:2])
def test_each_kind_of_innocent_draw_is_calibrated(innocent_probabilities, level: float) -> None:
    for kind, p in innocent_probabilities.items():
        count = int(np.count_nonzero(p <= level))
        assert count <= int(binom.ppf(MARGIN_QUANTILE, len(p), level)), (kind, count, len(p))



N_NOISY_WRONG = 1200
NOISY_BITS = 1024


@pytest.fixture(scope="module")
def noisy_long_codeword() -> tuple[np.ndarray, float, float]:
    """On a 1024-bit copy under 1 % noise (each bit's |z| a fraction of the clip): the wrong
    owners' probabilities, the true owner's, and what counting the owner's agreeing bits gives
    (the binomial tail of the hard decisions under the most confident pose, times the pose
    count the score pays)."""
    from meshmark.core.robust import pose_count
    from meshmark.core.robust.analysis import own
    from meshmark.testing.attacks import add_noise

    rng = np.random.default_rng(20261218)
    original_analysis = analysis_of(blob(subdivisions=5, seed=11))
    key = api.create_key(original_analysis, NOISY_BITS, target_snr_db=60.0)
    alice = owner_codeword(key.secret, "alice", key.n_bits)
    marked = api.embed(original_analysis, key, alice, target_snr_db=60.0).vertices
    noisy = add_noise(Mesh.from_arrays(marked, original_analysis.mesh.faces), 0.01, seed=3)
    analysis = api.analyze(noisy)
    codewords = {"alice": alice, **random_codewords(rng, N_NOISY_WRONG, NOISY_BITS, "w")}
    scores = api.detect(analysis, key, codewords, n_candidates=1)
    wrong = np.array([s.false_alarm_probability for o, s in scores.items() if o != "alice"])
    soft = api.extract(analysis, key)
    agree = int(np.count_nonzero(soft.bits[~soft.erased] == alice[~soft.erased]))
    counted = binom.sf(agree - 1, int(np.count_nonzero(~soft.erased)), 0.5)
    return wrong, scores["alice"].false_alarm_probability, counted * pose_count(own(analysis))


def test_a_noisy_long_codeword_reads_soft_and_stays_calibrated(noisy_long_codeword) -> None:
    """The soft score names the owner at least as surely as counting agreeing bits would (the
    grid of statistics.quantised_weights kept two levels for 1024 bits and scored below the
    count), no wrong owner matches, and at each level the wrong owners' rate stays within the
    binomial margin."""
    wrong, owner, counted = noisy_long_codeword
    assert owner <= min(counted, MATCH_THRESHOLD)
    assert len(wrong) >= 1000 and wrong.min() > MATCH_THRESHOLD
    for level in LEVELS:
        count = int(np.count_nonzero(wrong <= level))
        assert count <= int(binom.ppf(MARGIN_QUANTILE, len(wrong), level)), (level, count)


N_TAUBIN_WRONG = 1200


@pytest.fixture(scope="module")
def taubin_smoothed() -> tuple[np.ndarray, float, float]:
    """On a 64-bit copy after 60 Taubin steps, which the ordinary reading does not name (the
    Taubin-trend reading does: reading.read_pose_hypotheses): the wrong owners' probabilities
    (each the better of the two readings, as detect scores them), the owner's, and the owner's
    without the trend hypothesis."""
    from meshmark.core.robust import reading
    from meshmark.testing.attacks import taubin_smooth

    rng = np.random.default_rng(20261225)
    original_analysis = analysis_of(blob(subdivisions=4, seed=3))
    key = api.create_key(original_analysis, 64, secret=b"\x07" * 32)
    alice = owner_codeword(key.secret, "alice", key.n_bits)
    marked = api.embed(original_analysis, key, alice).vertices
    analysis = api.analyze(
        taubin_smooth(Mesh.from_arrays(marked, original_analysis.mesh.faces), 60)
    )
    codewords = {"alice": alice, **random_codewords(rng, N_TAUBIN_WRONG, key.n_bits, "w")}
    scores = api.detect(analysis, key, codewords, n_candidates=1)
    wrong = np.array([s.false_alarm_probability for o, s in scores.items() if o != "alice"])
    saved = reading.TAUBIN_TREND
    reading.TAUBIN_TREND = False
    try:
        without = api.detect(analysis, key, {"alice": alice}, n_candidates=1)["alice"]
    finally:
        reading.TAUBIN_TREND = saved
    return wrong, scores["alice"].false_alarm_probability, without.false_alarm_probability


def test_the_taubin_trend_reading_stays_calibrated(taubin_smoothed) -> None:
    """Every wrong owner is scored on both readings of every pose and keeps the better: each
    reading's share of the budget (reading.trend_factors) keeps the rate within the margin."""
    wrong, owner, without = taubin_smoothed
    assert owner <= MATCH_THRESHOLD < without  # the draws are read where the trend decides
    assert len(wrong) >= 1000 and wrong.min() > MATCH_THRESHOLD
    assert np.count_nonzero(wrong < 1.0) >= 100
    for level in LEVELS:
        count = int(np.count_nonzero(wrong <= level))
        assert count <= int(binom.ppf(MARGIN_QUANTILE, len(wrong), level)), (level, count)


# --- the QIM step's calibration (robust/embedding.py: calibrate_key) --------------------------


def _step_meshes():
    from meshmark.testing.shapes import rounded_box

    return [blob(5, seed=s) for s in (1, 2, 3)] + [rounded_box(5)]


def test_the_step_search_marks_the_calibration_codeword_once_or_twice(monkeypatch) -> None:
    """Each trial is a full embedding: the search chooses its steps on a prediction, so a key
    takes one or two (the search by trials alone took up to 10)."""
    from meshmark.core.robust import embedding

    trials: list[int] = []
    mark = embedding.mark

    def counted(*args, **kwargs):
        trials[-1] += 1
        return mark(*args, **kwargs)

    monkeypatch.setattr(embedding, "mark", counted)
    for mesh in _step_meshes():
        analysis = api.analyze(mesh)
        for secret in (b"\x01" * 32, b"\x02" * 32):
            for n_bits in (64, 256):
                trials.append(0)
                api.create_key(analysis, n_bits, secret=secret, target_snr_db=60.0)
    assert max(trials) <= 3, trials
    assert float(np.mean(trials)) <= 2.0, trials


@pytest.mark.parametrize("mesh_index", [0, 3])
def test_the_predicted_snr_is_what_the_trial_embedding_reads(mesh_index: int) -> None:
    """The prediction the search runs on (vertex passes only) reads within 0.1 dB of the full
    embedding at steps around the calibrated one, where SNR(step) jumps by tenths of a dB."""
    from meshmark.core.hashing import prf_bits
    from meshmark.core.metrics import snr_db
    from meshmark.core.robust import embedding
    from meshmark.core.robust.analysis import own
    from meshmark.core.robust.key import with_params

    mesh = _step_meshes()[mesh_index]
    analysis = own(api.analyze(mesh))
    key = api.create_key(analysis, 64, secret=b"\x03" * 32, target_snr_db=60.0)
    plan = embedding.embedding_plan(analysis, key)
    probe = prf_bits(key.secret, "robust:calibration", key.n_bits)
    predict = embedding._SnrModel(analysis, key, plan, probe)
    predict.first_step(60.0)  # measures the gain
    step = float(key.params["qim_step"])
    read, predicted = [], []
    for factor in np.linspace(0.97, 1.03, 7):
        trial = with_params(key, {"qim_step": step * factor})
        read.append(snr_db(mesh.vertices, embedding.mark(analysis, trial, probe, plan=plan)))
        predicted.append(predict(step * factor))
    assert np.ptp(read) > 0.1  # the steps span jumps worth predicting
    assert np.max(np.abs(np.subtract(read, predicted))) < 0.1, (read, predicted)


N_COLLUSION_WRONG = 1200
CUSTOMERS = ("alice", "bob", "carol", "dave", "erin")


@pytest.fixture(scope="module")
def collusion_probabilities() -> dict[int, tuple[np.ndarray, np.ndarray, float, float]]:
    """Averages of the first 2, 3 and 4 of five customers' copies, scored as the product scores
    them (api.detect: colluder hypotheses by default) against the five customers and 1,200
    random codewords: per average, the innocents' probabilities (random codewords and the
    customers not averaged, whose copies exist but were not used), the issued innocents' alone,
    and the best colluder's with the default and with the single-owner score alone."""
    from meshmark.core.robust.reading import detect

    rng = np.random.default_rng(20261219)
    original_analysis = analysis_of(blob(subdivisions=5, seed=13))
    # a fixed secret: the test is deterministic; how often a random key names a colluder is
    # the bench's question (bench/robustness/COLLUSION.md, KEY_VARIANCE.md)
    secret = hashlib.sha256(b"collusion calibration").digest()
    key = api.create_key(original_analysis, secret=secret)
    issued = {o: owner_codeword(key.secret, o, key.n_bits) for o in CUSTOMERS}
    copies = [api.embed(original_analysis, key, c).vertices for c in issued.values()]
    out = {}
    for k in (2, 3, 4):
        average = api.analyze(
            Mesh.from_arrays(np.mean(copies[:k], axis=0), original_analysis.mesh.faces)
        )
        guilty = CUSTOMERS[:k]
        codewords = {**issued, **random_codewords(rng, N_COLLUSION_WRONG, key.n_bits, f"w{k}-")}
        scores = api.detect(average, key, codewords, n_candidates=1)
        plain = detect(average, key, codewords, 1, colluders=1)
        innocent = np.array(
            [s.false_alarm_probability for o, s in scores.items() if o not in guilty]
        )
        customers = np.array([scores[o].false_alarm_probability for o in CUSTOMERS[k:]])
        out[k] = (innocent, customers, min(scores[o].false_alarm_probability for o in guilty),
                  min(plain[o].false_alarm_probability for o in guilty))  # fmt: skip
    return out


@pytest.mark.parametrize("k", [2, 3, 4])
def test_an_average_names_a_colluder_and_never_another_customer(
    collusion_probabilities, k: int
) -> None:
    """The average of k customers' copies: the default score names a colluder (better than the
    single-owner score from three copies on), never a customer whose copy was not averaged
    (they hold copies of the same asset), and the innocents' rate stays within the binomial
    margin at every level."""
    innocent, customers, colluder, plain = collusion_probabilities[k]
    assert colluder <= MATCH_THRESHOLD
    if k >= 3:
        assert colluder < plain
    assert customers.min() > MATCH_THRESHOLD
    assert len(innocent) >= 1000 and innocent.min() > MATCH_THRESHOLD
    for level in LEVELS:
        count = int(np.count_nonzero(innocent <= level))
        assert count <= int(binom.ppf(MARGIN_QUANTILE, len(innocent), level)), (level, count)
