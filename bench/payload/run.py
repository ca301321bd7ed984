"""Payload protection: registry ML matching of random PRF codewords vs a blind ECC payload.

The question (issue: "protect the payload with an error-correcting code read with soft
decisions; measure each choice, say what it bought"). meshmark today identifies an owner by
maximum-likelihood matching of the extractor's soft bits against every registered owner's keyed
random codeword (``hashing.owner_codeword``), with a Bonferroni-corrected false-alarm probability
(``statistics.score_many``), and accepts iff p <= 1e-6. The claim under test: that is already soft
ML decoding of a random code, so an ECC buys nothing. This script measures both on real attacked
copies, on the same models, key, attacks and extractor:

1. **Registry ML (current).** The copy carries ``owner_codeword(secret, 'owner-0', 64)`` (bench/
   paper's owner), 999 more owners are registered (``owner_codeword``). Identified iff the true
   owner has the lowest p and p <= 1e-6 with Bonferroni over the N = 1000 owners. The best wrong
   owner's -log10 p is the false-accusation margin.
2. **Blind ECC payload.** A second copy carries serial t (one of 1000) as 10 bits + CRC-16 + 6 tail
   bits, rate-1/2 K = 7 convolutional code (171/133) -> 64 bits, XOR a keyed PRF mask
   (``bench/payload/ecc.py``). Decoded by soft-decision Viterbi on the z-values (erased = 0), then
   the CRC: **yes** = serial t and CRC passes; **wrong** = another registered serial with a passing
   CRC (an undetected error: a false accusation); **unreg** = a passing CRC on a serial >= 1000
   (nobody accused); **no** = CRC fails. Also shown: exhaustive ML over the 1000 ECC codewords
   (``score_many`` on the ECC book) - what the code's structure does to registry matching, with
   the caveat that its binomial p carries no guarantee on copies of other registered owners.

Both copies are embedded with ``api.embed`` under one key created as bench/paper creates it (64
bits, robust profile, the paper's SNR, bench/paper's fixed secret), attacked with bench/paper's
``ATTACKS`` via its ``apply_attack``, and read with ``api.extract`` (the blind read-out under
the most confident pose; its pose choice does not look at any codeword, so Bonferroni over the N
owners alone is valid for it).

Also measured, to say where a difference comes from:

* a **control copy**: a second owner's PRF copy read by registry ML, so the difference between two
  copies of the same method (their channels differ with the bits they carry) is on the page beside
  the difference between the methods;
* an **exact soft tail** for registry ML computed here (256 levels per weight), beside the core's
  own exact tail (since 6974142 the core uses one too, on a coarser 2048-level grid; before, the
  Hoeffding bound): the two columns show what the grid costs; and plain ML decoding (true owner
  ranked first, no threshold);
* the unmarked original read with the key (any accusation is false);
* two-copy averaging collusion (the colluders' vertices averaged: naming a colluder is right, an
  innocent owner wrong);
* a synthetic Gaussian channel (z = a (2c - 1) + N(0, 1), paired trials) through all of the above,
  with far more trials than there are attacked copies;
* the noisy attacks whose readings fall between clean and chance, again under more noise seeds
  (chosen from the run's own readings: more real readings where the decoders can differ);
* a Monte Carlo of the Viterbi + CRC undetected-error rate;
* minimum pairwise distances of the two codebooks and the binomial p a wrong owner at that
  distance gets on an unattacked copy.

Nothing is hard-coded: every figure is measured when the script runs, on the core as it is.

    python bench/payload/run.py                     # everything, writes bench/payload/RESULTS.md
    python bench/payload/run.py --models bunny --no-write --mc 20000 --synthetic 100 --seeds 2
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import math
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # bench/: common
sys.path.insert(0, str(HERE))  # bench/payload/: ecc

import common  # noqa: E402

common.limit_threads()

import ecc  # noqa: E402
import numpy as np  # noqa: E402


def _load_paper():
    spec = importlib.util.spec_from_file_location(
        "bench_paper_run", HERE.parent / "paper" / "run.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


paper = _load_paper()

N_BITS = 64
PROFILE = "robust"
N_OWNERS = 1000
THRESHOLD = 1e-6  # meshmark's match threshold on the Bonferroni-corrected p
NLOG_THRESHOLD = -math.log10(THRESHOLD)
NLOG_CRC = ecc.CRC_BITS * math.log10(2.0)  # the CRC's 2^-16 as -log10 p: 4.82
TRUE_OWNER = paper.CODEWORD_OWNER  # 'owner-0', bench/paper's embedded owner
OTHER_OWNERS = [f"registered-{i:03d}" for i in range(1, N_OWNERS)]
SYNTH_AMPLITUDES = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
MC_AMPLITUDES = (0.0, 0.5, 0.75)
ECC_BOOK = "ECC (conv + CRC), any key"
# attacks with noise whose first readings fall in this raw-accuracy range (any copy) are re-run
# under --seeds more noise seeds: where the decoders can differ, chosen from this run's readings
MID_RANGE = (0.6, 0.95)


# ---------------------------------------------------------------------------------------------
# Codebooks


def books(secret: bytes) -> dict:
    """The two registries of one asset: PRF codewords (row 0 the true owner) and ECC codewords
    (row s = serial s) under the keyed mask, and the true serial."""
    from meshmark.core.hashing import derive_key, owner_codeword, prf_bits

    prf = np.array([owner_codeword(secret, o, N_BITS) for o in [TRUE_OWNER, *OTHER_OWNERS]])
    mask = prf_bits(secret, ecc.MASK_LABEL, N_BITS)
    true_serial = int.from_bytes(derive_key(secret, "bench/payload serial")[:4], "big") % N_OWNERS
    book = ecc.codewords(np.arange(N_OWNERS), mask)
    return {"prf": prf, "ecc": book, "mask": mask, "serial": true_serial}


def pairwise_distances(book: np.ndarray) -> np.ndarray:
    """(N, N) Hamming distances between the rows of a (N, 64) bool book (diagonal = 65)."""
    packed = np.packbits(book, axis=1).view(">u8")[:, 0]
    D = np.bitwise_count(packed[:, None] ^ packed[None, :]).astype(np.int64)
    np.fill_diagonal(D, N_BITS + 1)
    return D


def distance_report(book: np.ndarray) -> dict:
    """Minimum distance, its pair, and the distance histogram of a codebook."""
    from meshmark.core.statistics import SOFT_WEIGHT_CLIP, SoftBits, score

    D = pairwise_distances(book)
    i, j = np.unravel_index(np.argmin(D), D.shape)
    d = int(D[i, j])
    hist = np.bincount(D[np.triu_indices(len(book), 1)], minlength=N_BITS + 1)
    # an unattacked copy of owner i read perfectly (every bit at the weight clip), scored as owner j
    z = np.where(book[i], SOFT_WEIGHT_CLIP, -SOFT_WEIGHT_CLIP)
    clean = SoftBits(z, np.zeros(N_BITS, bool), np.ones(N_BITS, np.int64))
    s = score(clean, book[j], N_OWNERS)
    return {
        "min": d,
        "pair": (int(i), int(j)),
        "hist": hist.tolist(),
        "nlp_at_min": -s.log10_false_alarm + 0.0,
        "agree_at_min": s.bits_agree,
    }


# ---------------------------------------------------------------------------------------------
# The two decoders on one reading


EXACT_STEPS = 256  # weight grid of the exact soft tail: SOFT_WEIGHT_CLIP / 256


def exact_soft_nlp(soft, book: np.ndarray, n_candidates: int) -> tuple[np.ndarray, np.ndarray]:
    """-log10 of an exact, Bonferroni-corrected p for every row of ``book`` (and each row's
    weighted agreement A): this bench's own exact tail (256 levels per weight), beside the core's.

    The statistic is the core's soft one (agreements weighted by |z| clipped at the core's
    SOFT_WEIGHT_CLIP), with the weights rounded to a grid of EXACT_STEPS levels so that its null
    distribution can be computed exactly: conditioned on the reading, an independent uniform
    codeword agrees on each bit with probability 1/2 independently, so the weighted agreement count
    A = sum q_i [agree_i] has the distribution of sum q_i B_i, B_i ~ Bernoulli(1/2), computed by
    64 shift-and-add convolutions. P(A >= observed) is then exact (no factor 2: one statistic).
    """
    from meshmark.core.statistics import SOFT_WEIGHT_CLIP

    use = ~soft.erased
    w = np.minimum(np.abs(soft.z[use]), SOFT_WEIGHT_CLIP)
    q = np.rint(w * (EXACT_STEPS / SOFT_WEIGHT_CLIP)).astype(np.int64)
    pmf = np.zeros(int(q.sum()) + 1)
    pmf[0] = 1.0
    for qi in q[q > 0]:
        shifted = np.zeros_like(pmf)
        shifted[qi:] = pmf[:-qi]
        pmf = 0.5 * (pmf + shifted)
    tail = np.cumsum(pmf[::-1])[::-1]  # tail[a] = P(A >= a)
    agree = soft.bits[use][None, :] == np.asarray(book, bool)[:, use]
    A = agree.astype(np.int64) @ q
    with np.errstate(divide="ignore"):
        log_p = np.log10(tail[A]) + math.log10(max(n_candidates, 1))
    return -np.minimum(log_p, 0.0) + 0.0, A


def exact_tail_self_test(seed: int = 3) -> list[str]:
    """The exact tail with equal weights is the binomial tail; under the null it is valid."""
    from scipy.stats import binom

    from meshmark.core.statistics import SOFT_WEIGHT_CLIP, SoftBits

    rng = np.random.default_rng(seed)
    fails = []
    book = rng.random((200, N_BITS)) < 0.5
    z = np.where(rng.random(N_BITS) < 0.5, 1.0, -1.0) * SOFT_WEIGHT_CLIP * 2  # all clipped
    soft = SoftBits(z, np.zeros(N_BITS, bool), np.ones(N_BITS, np.int64))
    nlp, _ = exact_soft_nlp(soft, book, 1)
    k = np.count_nonzero(soft.bits[None, :] == book, axis=1)
    ref = -np.minimum(binom.logsf(k - 1, N_BITS, 0.5) / math.log(10.0), 0.0)
    if not np.allclose(nlp, ref, atol=1e-9):
        fails.append("exact soft tail with equal weights differs from the binomial tail")
    # null: uniform codewords against fixed readings; P(p <= alpha) must not exceed alpha
    hits = {0.01: 0, 0.1: 0}
    for _ in range(40):
        zz = rng.normal(0.0, 1.5, N_BITS)
        erased = rng.random(N_BITS) < 0.1
        nlp, _ = exact_soft_nlp(SoftBits(zz, erased, np.ones(N_BITS, np.int64)), book, 1)
        for alpha in hits:
            hits[alpha] += int(np.count_nonzero(nlp >= -math.log10(alpha)))
    for alpha, h in hits.items():
        n = 40 * len(book)
        if h > alpha * n + 4 * math.sqrt(alpha * n):
            fails.append(f"exact soft tail: {h}/{n} nulls at p <= {alpha}")
    return fails


def read_ml(soft, prf: np.ndarray, true_row: int = 0) -> dict:
    from meshmark.core.metrics import bit_accuracy
    from meshmark.core.statistics import score_many

    nlp = -np.array([s.log10_false_alarm for s in score_many(soft, prf, N_OWNERS)]) + 0.0
    others = np.delete(nlp, true_row)
    best_wrong = float(others.max())
    strictly_best = bool(nlp[true_row] > best_wrong)
    ex, A = exact_soft_nlp(soft, prf, N_OWNERS)
    ex_wrong = float(np.delete(ex, true_row).max())
    return {
        "exact_true": float(ex[true_row]),
        "exact_wrong": ex_wrong,
        "id_exact": bool(ex[true_row] > ex_wrong and ex[true_row] >= NLOG_THRESHOLD),
        "id_exact_crc_level": bool(ex[true_row] > ex_wrong and ex[true_row] >= NLOG_CRC),
        # plain ML decoding, no certification: the true owner's weighted agreement is the highest
        "rank1": bool(A[true_row] > np.delete(A, true_row).max()),
        "acc": bit_accuracy(prf[true_row], soft.bits, soft.erased),
        "erased": int(np.count_nonzero(soft.erased)),
        "nlp_true": float(nlp[true_row]),
        "nlp_wrong": best_wrong,
        "id": strictly_best and nlp[true_row] >= NLOG_THRESHOLD,
        "id_crc_level": strictly_best and nlp[true_row] >= NLOG_CRC,
        "accused": [int(k) for k in np.flatnonzero(nlp >= NLOG_THRESHOLD)],
        "nlp_all": nlp,  # dropped before the result leaves the worker
    }


def read_ecc(soft, b: dict, true_serial: int | None) -> dict:
    from meshmark.core.metrics import bit_accuracy
    from meshmark.core.statistics import SOFT_WEIGHT_CLIP, score_many

    def outcome_of(serial: int, crc_ok: bool) -> str:
        if not crc_ok:
            return "no"
        if serial >= N_OWNERS:
            return "unreg"
        return "yes" if serial == true_serial else "wrong"

    z = np.where(soft.erased, 0.0, soft.z)
    # as read, and with |z| clipped like the core's soft weights (a variant of the same decoder)
    zs = np.stack([z, np.clip(z, -SOFT_WEIGHT_CLIP, SOFT_WEIGHT_CLIP)])
    serials, oks, metric = ecc.decode(zs, b["mask"])
    serial, crc_ok = int(serials[0]), bool(oks[0])
    out = {
        "serial": serial,
        "crc_ok": crc_ok,
        "outcome": outcome_of(serial, crc_ok),
        "outcome_clipped": outcome_of(int(serials[1]), bool(oks[1])),
        "metric": float(metric[0]),
    }
    if true_serial is not None:
        nlp = -np.array([s.log10_false_alarm for s in score_many(soft, b["ecc"], N_OWNERS)]) + 0.0
        others = np.delete(nlp, true_serial)
        out.update(
            acc=bit_accuracy(b["ecc"][true_serial], soft.bits, soft.erased),
            erased=int(np.count_nonzero(soft.erased)),
            book_nlp_true=float(nlp[true_serial]),
            book_nlp_wrong=float(others.max()),
            book_id=bool(nlp[true_serial] > others.max() and nlp[true_serial] >= NLOG_THRESHOLD),
        )
    return out


# ---------------------------------------------------------------------------------------------
# One job: one model


def run_model(model: str, attack_ids: list[str], n_pairs: int, n_seeds: int = 0) -> dict:
    from meshmark.core import api, robust
    from meshmark.core.errors import MeshmarkError

    t0 = time.perf_counter()
    mesh = common.load_mesh(model)
    target = paper.PAPER_SNR[N_BITS][model]
    analysis = api.analyze(mesh, PROFILE)
    secret = paper._secret(model, N_BITS, PROFILE)
    key = api.create_key(analysis, N_BITS, secret=secret, target_snr_db=target)
    b = books(key.secret)
    t = b["serial"]
    out: dict = {
        "model": model,
        "vertices": mesh.n_vertices,
        "target_snr_db": target,
        "serial": t,
        "attacks": {},
        "collusion": [],
    }

    def embed(bits):
        res = api.embed(analysis, key, bits, target_snr_db=target)
        return mesh.with_vertices(res.vertices), res.snr_db

    marked = {}
    marked["ml"], out["snr_ml"] = embed(b["prf"][0])
    # control: a second owner's PRF copy, to see how much two copies differ by their bits alone
    marked["ml2"], out["snr_ml2"] = embed(b["prf"][1])
    marked["ecc"], out["snr_ecc"] = embed(b["ecc"][t])

    def read(m):
        return api.extract(api.analyze(m, PROFILE), key)

    # the unmarked original, read with the key: every owner is innocent
    soft = api.extract(analysis, key)
    ml = read_ml(soft, b["prf"])
    out["unmarked"] = {
        "ml_best_nlp": max(ml["nlp_true"], ml["nlp_wrong"]),
        "ml_exact_best": max(ml["exact_true"], ml["exact_wrong"]),
        "ml_accused": len(ml["accused"]),
        "ecc": read_ecc(soft, b, None),
        "poses": robust.pose_count(analysis) if hasattr(robust, "pose_count") else None,
    }

    for _table, family, label, steps, _fig in paper.ATTACKS:
        aid = paper.attack_id(family, label)
        if aid not in attack_ids:
            continue
        row: dict = {}
        for method in ("ml", "ecc", "ml2"):
            try:
                soft = read(paper.apply_attack(marked[method], steps))
            except MeshmarkError as e:
                row[method] = {"error": f"{type(e).__name__}: {e}"}
                continue
            if method == "ecc":
                row[method] = read_ecc(soft, b, t)
            else:
                row[method] = read_ml(soft, b["prf"], true_row=0 if method == "ml" else 1)
                row[method].pop("nlp_all", None)
        out["attacks"][aid] = row

    # the noisy attacks whose copies read between clean and chance, again under other noise seeds
    # (more real readings where the decoders can differ); bench/paper's apply_attack reads its
    # module's NOISE_SEED at call time
    def mid_range(row: dict) -> bool:
        return any(MID_RANGE[0] < r.get("acc", -1.0) < MID_RANGE[1] for r in row.values())

    out["seeds"] = {}
    base_seed = paper.NOISE_SEED
    for _table, family, label, steps, _fig in paper.ATTACKS:
        aid = paper.attack_id(family, label)
        row = out["attacks"].get(aid)
        if row is None or not any(k == "noise" for k, _ in steps) or not mid_range(row):
            continue
        runs = []
        for k in range(1, n_seeds + 1):
            paper.NOISE_SEED = base_seed + k
            rec = {}
            try:
                for method in ("ml", "ecc", "ml2"):
                    soft = read(paper.apply_attack(marked[method], steps))
                    if method == "ecc":
                        rec[method] = read_ecc(soft, b, t)
                    else:
                        rec[method] = read_ml(soft, b["prf"], true_row=0 if method == "ml" else 1)
                        rec[method].pop("nlp_all", None)
            except MeshmarkError:
                continue
            finally:
                paper.NOISE_SEED = base_seed
            runs.append(rec)
        out["seeds"][aid] = runs

    # two-copy averaging collusion: the true owner with its nearest neighbour in each book (the
    # hardest partner), then with other owners in a fixed keyed order
    rng = np.random.default_rng(int.from_bytes(secret[:8], "big"))
    for method, book, true_row in (("ml", b["prf"], 0), ("ecc", b["ecc"], t)):
        D = pairwise_distances(book)[true_row]
        partners = [int(np.argmin(D))]
        partners += [int(p) for p in rng.permutation(N_OWNERS) if p not in (true_row, partners[0])]
        for partner in partners[:n_pairs]:
            other, _ = embed(book[partner])
            colluded = mesh.with_vertices(0.5 * (marked[method].vertices + other.vertices))
            rec = {"method": method, "partner": partner, "distance": int(D[partner])}
            try:
                soft = read(colluded)
            except MeshmarkError as e:
                rec["outcome"] = f"error {type(e).__name__}"
                out["collusion"].append(rec)
                continue
            colluders = {true_row, partner}
            if method == "ml":
                r = read_ml(soft, book)
                accused = set(r["accused"])
                rec["accused"] = sorted(accused)
                rec["outcome"] = (
                    "innocent" if accused - colluders else "colluder" if accused else "none"
                )
                nlp = r["nlp_all"]
                innocent = np.delete(nlp, sorted(colluders))
                rec["nlp"] = (float(nlp[true_row]), float(nlp[partner]), float(innocent.max()))
            else:
                r = read_ecc(soft, b, None)
                rec["serial"] = r["serial"]
                rec["outcome"] = {"no": "none", "unreg": "none"}.get(r["outcome"]) or (
                    "colluder" if r["serial"] in colluders else "innocent"
                )
            out["collusion"].append(rec)
    out["t_total"] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------------------------------------
# Synthetic channel and Monte Carlo (no mesh: the decoders alone)


def synthetic(secret: bytes, trials: int, seed: int = 7) -> list[dict]:
    """Gaussian soft values z = a (2c - 1) + N(0, 1) through the two decoders: the same noise draw
    on the PRF owner's and on the ECC serial's codeword (paired trials; bit accuracy Phi(a))."""
    from scipy.stats import norm

    from meshmark.core.statistics import SoftBits

    b = books(secret)
    rng = np.random.default_rng(seed)
    none = np.zeros(N_BITS, bool)
    ones = np.ones(N_BITS, np.int64)
    sign_ml = np.where(b["prf"][0], 1.0, -1.0)
    sign_ecc = np.where(b["ecc"][b["serial"]], 1.0, -1.0)
    rows = []
    for a in SYNTH_AMPLITUDES:
        noise = rng.normal(size=(trials, N_BITS))
        z_ecc = a * sign_ecc + noise
        serial, crc_ok, _ = ecc.decode(z_ecc, b["mask"])
        row = {
            "a": a,
            "acc": float(norm.cdf(a)),
            "trials": trials,
            "ecc_yes": int(np.count_nonzero(crc_ok & (serial == b["serial"]))),
            "ecc_wrong": int(
                np.count_nonzero(crc_ok & (serial != b["serial"]) & (serial < N_OWNERS))
            ),
            "ecc_viterbi_right": int(np.count_nonzero(serial == b["serial"])),
        }
        kinds = ("id", "id_crc_level", "id_exact", "id_exact_crc_level", "rank1")
        counts = dict.fromkeys((*kinds, "book_id"), 0)
        wrong_max = exact_wrong_max = -np.inf
        for k in range(trials):
            r = read_ml(SoftBits(a * sign_ml + noise[k], none, ones), b["prf"])
            for c in kinds:
                counts[c] += r[c]
            wrong_max = max(wrong_max, r["nlp_wrong"])
            exact_wrong_max = max(exact_wrong_max, r["exact_wrong"])
            counts["book_id"] += read_ecc(SoftBits(z_ecc[k], none, ones), b, b["serial"])["book_id"]
        row.update(counts, ml_wrong_max=wrong_max, exact_wrong_max=exact_wrong_max)
        rows.append(row)
    return rows


def monte_carlo(secret: bytes, trials: int, seed: int = 11) -> list[dict]:
    """Viterbi + CRC on z = a (2c - 1) + N(0, 1): how often a decode that is not the true serial
    passes the CRC (a = 0: no mark at all)."""
    b = books(secret)
    rng = np.random.default_rng(seed)
    sign = np.where(b["ecc"][b["serial"]], 1.0, -1.0)
    rows = []
    for a in MC_AMPLITUDES:
        yes = wrong = unreg = 0
        for start in range(0, trials, 20000):
            n = min(20000, trials - start)
            serial, ok, _ = ecc.decode(a * sign + rng.normal(size=(n, N_BITS)), b["mask"])
            right = ok & (serial == b["serial"])
            yes += int(np.count_nonzero(right))
            wrong += int(np.count_nonzero(ok & ~right & (serial < N_OWNERS)))
            unreg += int(np.count_nonzero(ok & (serial >= N_OWNERS)))
        rows.append({"a": a, "trials": trials, "yes": yes, "wrong": wrong, "unreg": unreg})
    return rows


# ---------------------------------------------------------------------------------------------
# Reporting


def nlp_str(x: float) -> str:
    return f"{x:.1f}"


def ml_cell(r: dict) -> str:
    if "error" in r:
        return "err | | | "
    mark = "**yes**" if r["id"] else "no"
    ex = "yes" if r["id_exact"] else "no"
    return (
        f"{mark} | {nlp_str(r['nlp_true'])} / {nlp_str(r['nlp_wrong'])} | {ex} "
        f"{nlp_str(r['exact_true'])} / {nlp_str(r['exact_wrong'])} | {100 * r['acc']:.1f}"
    )


def ecc_cell(r: dict) -> str:
    if "error" in r:
        return "err | | "
    o = r["outcome"]
    mark = {"yes": "**yes**", "wrong": f"**WRONG** ({r['serial']})", "unreg": "no (unreg)"}.get(
        o, "no"
    )
    book = "yes" if r["book_id"] else "no"
    return (
        f"{mark} | {100 * r['acc']:.1f} | {book} {nlp_str(r['book_nlp_true'])} / "
        f"{nlp_str(r['book_nlp_wrong'])}"
    )


def render(
    results: list[dict], dist: dict, synth: list[dict], mc: list[dict], header: dict, args
) -> str:
    L: list[str] = []
    L.append("# bench/payload: registry ML matching vs a blind soft-decoded ECC payload\n")
    L.append(f"- command: `{header['command']}` (from the repository root)")
    L.append(f"- date: {header['date']}; revision {header['revision']}{header['dirty']}")
    L.append(
        f"- machine: {header['machine']}; {args.jobs} worker process(es), one BLAS thread each"
    )
    L.append(f"- total wall time: {header['wall'] / 60:.1f} min")
    L.append(
        f"- models: `{common.MODELS_DIR}` ({', '.join(r['model'] for r in results)}); "
        f"{N_BITS} bits, profile {PROFILE}, key as bench/paper makes it (its secret, "
        "`create_key(..., target_snr_db=paper SNR)`); bench/paper's `ATTACKS` through its "
        "`apply_attack`; every reading is `api.extract` of the attacked copy."
    )
    L.append(
        f"- **ML**: copy marked with `owner_codeword(secret, '{TRUE_OWNER}', 64)`; "
        f"`score_many` against {N_OWNERS} registered owners' PRF codewords, Bonferroni "
        f"n_candidates = {N_OWNERS}; identified iff the true owner is strictly best and "
        f"p <= {THRESHOLD:g}. Cell: identified | -log10 p true / best wrong | raw bit accuracy %."
    )
    L.append(
        "- **ECC**: second copy (same key, second `api.embed`) marked with serial t: 10 bits + "
        "CRC-16/CCITT + 6 tail bits, rate-1/2 K=7 (171, 133) convolutional code, XOR "
        f"`prf_bits(secret, '{ecc.MASK_LABEL}', 64)`; soft Viterbi on z (erased = 0), then the "
        "CRC. Cell: decoded (yes / no / **WRONG** (serial) = passing CRC on another registered "
        "serial / no (unreg) = passing CRC on a serial >= 1000) | raw bit accuracy % | "
        "exhaustive ML over the 1000 ECC codewords: identified, -log10 p true / best wrong "
        "(the core's binomial p, which carries no guarantee for a structured book on copies of "
        "other registered owners; shown for what the Viterbi + CRC decoder leaves on the table)."
    )
    L.append(
        "- pose: both methods read the one `api.extract` reading (the most confident pose, "
        "chosen without looking at any codeword). The product's `api.detect` instead scores "
        "every pose hypothesis and pays for them in the Bonferroni factor, so bench/paper's "
        "-log10 p differ a little from the ML column here. An ECC decoder trying the same poses "
        "would multiply its CRC false passes by their number."
    )
    L.append(
        "- SNR achieved: "
        + "; ".join(
            f"{r['model']} ML copy {r['snr_ml']:.2f} dB, ECC copy {r['snr_ecc']:.2f} dB, control "
            f"copy {r['snr_ml2']:.2f} dB (target {r['target_snr_db']:.2f})"
            for r in results
        )
    )
    L.append("")
    findings_at = len(L)

    # per cell table
    L.append("## Per model x attack\n")
    L.append(
        "| model | attack | ML id | ML -log10 p true / wrong | ML exact tail: id, -log10 p "
        "true / wrong | ML acc % | ECC decoded | ECC acc % | ECC-book ML id, -log10 p true / "
        "wrong | control: 2nd owner's ML copy id, acc % |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    cells = []
    for r in results:
        for aid, row in r["attacks"].items():
            c = row.get("ml2", {})
            ctrl = "err" if "error" in c else f"{'yes' if c['id'] else 'no'} {100 * c['acc']:.1f}"
            L.append(
                f"| {r['model']} | {aid} | {ml_cell(row['ml'])} | {ecc_cell(row['ecc'])} | {ctrl} |"
            )
            cells.append((r["model"], aid, row))
    L.append("")

    # summary
    ok = [
        (m, a, row) for m, a, row in cells if "error" not in row["ml"] and "error" not in row["ecc"]
    ]
    n = len(ok)
    ml_id = sum(row["ml"]["id"] for _, _, row in ok)
    ml_id16 = sum(row["ml"]["id_crc_level"] for _, _, row in ok)
    outcomes = [row["ecc"]["outcome"] for _, _, row in ok]
    ecc_yes = outcomes.count("yes")
    book_id = sum(row["ecc"]["book_id"] for _, _, row in ok)
    both = sum(row["ml"]["id"] and row["ecc"]["outcome"] == "yes" for _, _, row in ok)
    ml_only = [f"{m} {a}" for m, a, row in ok if row["ml"]["id"] and row["ecc"]["outcome"] != "yes"]
    ecc_only = [
        f"{m} {a}" for m, a, row in ok if not row["ml"]["id"] and row["ecc"]["outcome"] == "yes"
    ]
    worst_wrong = max(row["ml"]["nlp_wrong"] for _, _, row in ok)
    ml_false = sum(row["ml"]["nlp_wrong"] >= NLOG_THRESHOLD for _, _, row in ok)
    exact_false = sum(row["ml"]["exact_wrong"] >= NLOG_THRESHOLD for _, _, row in ok)
    ml_exact16 = sum(row["ml"]["id_exact_crc_level"] for _, _, row in ok)
    worst_exact_wrong = max(row["ml"]["exact_wrong"] for _, _, row in ok)
    ml_exact = sum(row["ml"]["id_exact"] for _, _, row in ok)
    ml_rank1 = sum(row["ml"]["rank1"] for _, _, row in ok)
    ctrl_ok = [row["ml2"] for _, _, row in ok if "error" not in row["ml2"]]
    ml2_id = sum(c["id"] for c in ctrl_ok)
    ml_vs_ml2 = sum(
        row["ml"]["id"] != row["ml2"]["id"] for _, _, row in ok if "error" not in row["ml2"]
    )
    ml_vs_ecc = sum(row["ml"]["id"] != (row["ecc"]["outcome"] == "yes") for _, _, row in ok)
    worst_book_wrong = max(row["ecc"]["book_nlp_wrong"] for _, _, row in ok)
    acc_ml = np.mean([row["ml"]["acc"] for _, _, row in ok])
    acc_ecc = np.mean([row["ecc"]["acc"] for _, _, row in ok])
    L.append("## Summary\n")
    L.append(f"Over {n} model x attack cells (each method on its own marked copy):\n")
    L.append("| | identified | wrong owner named | notes |")
    L.append("|---|---|---|---|")
    L.append(
        f"| registry ML, p <= {THRESHOLD:g} (current) | **{ml_id} / {n}** | {ml_false} (best wrong "
        f"-log10 p, max over cells: {worst_wrong:.1f}) | mean raw bit accuracy "
        f"{100 * acc_ml:.1f} % |"
    )
    L.append(
        f"| registry ML at the CRC's level, p <= 2^-16 | {ml_id16} / {n} | - | the same "
        f"false-accusation rate as the ECC below (exact tail at this level: {ml_exact16} / {n}) |"
    )
    L.append(
        f"| ECC, Viterbi + CRC-16 | **{ecc_yes} / {n}** | {outcomes.count('wrong')} "
        f"(+ {outcomes.count('unreg')} passing CRCs on unregistered serials) | "
        f"mean raw bit accuracy {100 * acc_ecc:.1f} %; {outcomes.count('no')} CRC failures |"
    )
    ecc_clip = [row["ecc"]["outcome_clipped"] for _, _, row in ok]
    L.append(
        f"| ECC, Viterbi on z clipped at the core's weight clip + CRC-16 | {ecc_clip.count('yes')}"
        f" / {n} | {ecc_clip.count('wrong')} | a variant of the decoder's metric |"
    )
    L.append(
        f"| ML over the ECC book (p without guarantee) | {book_id} / {n} | - | best wrong "
        f"-log10 p, max over cells: {worst_book_wrong:.1f} |"
    )
    L.append(
        f"| registry ML, exact soft tail, p <= {THRESHOLD:g} (this bench's 256-level grid) | "
        f"{ml_exact} / {n} | "
        f"{exact_false} (best wrong -log10 p, max over cells: {worst_exact_wrong:.1f}) | same "
        "reading, same "
        "PRF book, a tighter valid p |"
    )
    L.append(
        f"| control: registry ML on a second owner's copy, p <= {THRESHOLD:g} | {ml2_id} / "
        f"{len(ctrl_ok)} | - | differs from the first ML copy in {ml_vs_ml2} cells (ML vs ECC: "
        f"{ml_vs_ecc}): copy-to-copy variation with the same method |"
    )
    L.append(
        f"| ML decoding alone (true owner ranked first, no threshold) | {ml_rank1} / {n} | "
        f"- | in {n - ml_rank1} cells the true owner is not strictly first; what certification "
        "costs |"
    )
    L.append("")
    L.append(
        f"Both identified: {both}; ML only: {len(ml_only)}"
        + (f" ({', '.join(ml_only)})" if ml_only else "")
        + f"; ECC only: {len(ecc_only)}"
        + (f" ({', '.join(ecc_only)})" if ecc_only else "")
        + ".\n"
    )

    mid = sum(0.75 < row[k]["acc"] < 0.95 for _, _, row in ok for k in ("ml", "ecc"))
    ecc_only_exact = sum(
        row["ml"]["id_exact"]
        for _, _, row in ok
        if not row["ml"]["id"] and row["ecc"]["outcome"] == "yes"
    )
    if ecc_only:
        L.append(
            f"Of the {len(ecc_only)} ECC-only cells, registry ML with the exact soft tail (same "
            f"PRF copy, p <= {THRESHOLD:g}) identifies {ecc_only_exact}.\n"
        )

    # accuracy bins
    L.append(
        "Success against raw bit accuracy of the copy (cells binned by their own copy's "
        "accuracy):\n"
    )
    L.append("| raw bit accuracy | ML cells | ML identified | ECC cells | ECC decoded |")
    L.append("|---|---|---|---|---|")
    edges = [0.0, 0.6, 0.75, 0.85, 0.9, 0.95, 1.0001]
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        mlc = [row["ml"] for _, _, row in ok if lo <= row["ml"]["acc"] < hi]
        ecc_c = [row["ecc"] for _, _, row in ok if lo <= row["ecc"]["acc"] < hi]
        L.append(
            f"| {100 * lo:.0f} - {min(100.0, 100 * hi):.0f} % | {len(mlc)} | "
            f"{sum(c['id'] for c in mlc)} | {len(ecc_c)} | "
            f"{sum(c['outcome'] == 'yes' for c in ecc_c)} |"
        )
    L.append("")

    # extra seeds
    seeded = [(r["model"], aid, runs) for r in results for aid, runs in r.get("seeds", {}).items()]
    seeds_tot = None
    if any(runs for _, _, runs in seeded):
        L.append("## The mid-range attacks under more noise seeds\n")
        L.append(
            "The attacks with noise where some copy of the model read between "
            f"{100 * MID_RANGE[0]:.0f} and {100 * MID_RANGE[1]:.0f} % raw bit accuracy above "
            "(chosen from this run's readings), attacked again under other noise seeds "
            "(bench/paper's seed + 1, + 2, ...), each copy read by its method. Counts of "
            "identified / decoded out of the seeds that ran.\n"
        )
        L.append(
            "| attack | model | seeds | ML (core) | ML exact tail | control ML copy | ECC | "
            "ECC wrong | mean raw acc ML / ECC % |"
        )
        L.append("|---|---|---|---|---|---|---|---|---|")
        seeds_tot = dict.fromkeys(("n", "ml", "ex", "ml2", "ecc", "wrong"), 0)
        for model, aid, runs in sorted(seeded, key=lambda x: (x[1], x[0])):
            if not runs:
                continue
            c = {
                "n": len(runs),
                "ml": sum(x["ml"]["id"] for x in runs),
                "ex": sum(x["ml"]["id_exact"] for x in runs),
                "ml2": sum(x["ml2"]["id"] for x in runs),
                "ecc": sum(x["ecc"]["outcome"] == "yes" for x in runs),
                "wrong": sum(x["ecc"]["outcome"] == "wrong" for x in runs),
            }
            for k2 in seeds_tot:
                seeds_tot[k2] += c[k2]
            acc_m = 100 * np.mean([x["ml"]["acc"] for x in runs])
            acc_e = 100 * np.mean([x["ecc"]["acc"] for x in runs])
            L.append(
                f"| {aid} | {model} | {c['n']} | {c['ml']} | {c['ex']} | {c['ml2']} | {c['ecc']} | "
                f"{c['wrong']} | {acc_m:.1f} / {acc_e:.1f} |"
            )
        t = seeds_tot
        L.append(
            f"| **all** | | {t['n']} | **{t['ml']}** | **{t['ex']}** | {t['ml2']} | "
            f"**{t['ecc']}** | {t['wrong']} | |"
        )
        L.append("")

    # unmarked
    L.append("## Unmarked original read with the key (every owner innocent)\n")
    L.append(
        "| model | ML best -log10 p over 1000 owners (core / exact tail) | ML owners accused | "
        "ECC decode | pose hypotheses of this suspect (`robust.pose_count`) |"
    )
    L.append("|---|---|---|---|---|")
    for r in results:
        u = r["unmarked"]
        e = u["ecc"]
        dec = "CRC fails" if not e["crc_ok"] else f"CRC passes, serial {e['serial']} (FALSE)"
        L.append(
            f"| {r['model']} | {u['ml_best_nlp']:.1f} / {u['ml_exact_best']:.1f} | "
            f"{u['ml_accused']} | {dec} | {u['poses']} |"
        )
    L.append("")

    # guarantees and distances
    L.append("## False-accusation guarantees and codebook distances\n")
    p_ml = f"{THRESHOLD:g}"
    L.append(
        f"- **ML**: an owner is named only at Bonferroni-corrected p <= {p_ml}, and for PRF "
        "codewords that p is exact (conditioned on the reading, an innocent owner's codeword is "
        "independent uniform bits, each agreeing with probability 1/2: the core's exact tail of "
        "the confidence-weighted agreement), so P(any innocent named) <= "
        f"{p_ml} per reading, for unmarked copies and copies of other owners alike. The margin is "
        "measured above (best wrong owner's -log10 p)."
    )
    L.append(
        f"- **ECC**: the only check is the CRC: a decode that went wrong passes it with "
        f"probability ~2^-16 = {2.0**-16:.2e} per decode (x {N_OWNERS}/1024 for landing on a "
        f"registered serial), i.e. {2.0**-16 / THRESHOLD:.0f}x looser than ML's {THRESHOLD:g}, "
        "with no per-case evidence "
        "figure: a passing CRC says nothing about how strong the reading was. Monte Carlo of "
        "Viterbi + CRC on z = a(2c - 1) + N(0, 1):"
    )
    L.append("")
    L.append(
        "| a | bit accuracy | trials | decoded right | passing CRC, wrong registered serial | "
        "passing CRC, unregistered | undetected-error rate among wrong decodes |"
    )
    L.append("|---|---|---|---|---|---|---|")
    from scipy.stats import norm

    for row in mc:
        bad = row["trials"] - row["yes"]
        rate = (row["wrong"] + row["unreg"]) / bad if bad else float("nan")
        L.append(
            f"| {row['a']:g} | {100 * norm.cdf(row['a']):.1f} % | {row['trials']} | "
            f"{row['yes']} | {row['wrong']} | {row['unreg']} | {rate:.2e} "
            f"(2^-16 = {2.0**-16:.2e}) |"
        )
    L.append("")
    L.append(
        "Minimum pairwise Hamming distance among the 1000 codewords of one asset (the mask "
        "cancels in a distance), and the p that `score` gives the nearest wrong owner on an "
        "unattacked copy read perfectly (every bit at the weight clip), n_candidates = 1000:\n"
    )
    L.append(
        "| book | min distance | pairs at distance <= 20 (binomial expectation) | "
        "agreements of the nearest wrong owner | its -log10 p |"
    )
    L.append("|---|---|---|---|---|")
    from scipy.stats import binom

    pairs = N_OWNERS * (N_OWNERS - 1) // 2
    for name, d in dist.items():
        close = sum(d["hist"][:21])
        L.append(
            f"| {name} | {d['min']} | {close} ({pairs * binom.cdf(20, N_BITS, 0.5):.0f}) | "
            f"{d['agree_at_min']} / 64 | {d['nlp_at_min']:.2f} |"
        )
    hist_e = dist[ECC_BOOK]["hist"]
    nz = [(k, c) for k, c in enumerate(hist_e) if c][:6]
    L.append("")
    L.append(
        "ECC book distance histogram, lowest distances: "
        + ", ".join(
            f"d = {k}: {c} pairs (binomial {pairs * binom.pmf(k, N_BITS, 0.5):.0f})" for k, c in nz
        )
        + ".\n"
    )
    L.append(
        "Why a structured book must not be scored with the binomial model: its p assumes that an "
        "innocent owner's codeword is independent of the copy. For PRF codewords that holds for "
        "unmarked copies and for copies of other owners alike, and the minimum distance above is "
        "just the extreme of 499,500 Binomial(64, 1/2) draws, which the Bonferroni factor "
        "already pays for. For the ECC book it holds only for unmarked copies (the keyed mask "
        "makes each codeword uniform). On a copy of owner A, owner B's agreement is 64 - d(A, B) "
        "up to channel errors, and d(A, B) is fixed by the code (every difference is a codeword "
        "of the linear code): the distances do not follow Binomial(64, 1/2) (see the histogram), "
        "so the p is not a probability. What protects B is the book's distance spectrum, which "
        "has to be checked code by code. Here the minimum distance is measured, not assumed: "
        "compare the two rows above. The accusation test has to be the decoder's own (here the "
        "CRC)."
    )
    L.append("")

    # collusion
    L.append("## Two-copy averaging collusion (extra)\n")
    L.append(
        "Vertices of the true owner's copy and a partner's copy averaged; partner = the "
        "nearest codeword in the book first, then others. **colluder** = a colluder named "
        "(right), **innocent** = an innocent owner named (false accusation), none = nobody.\n"
    )
    L.append("| model | method | partner (distance) | outcome |")
    L.append("|---|---|---|---|")
    for r in results:
        for c in r["collusion"]:
            extra = ""
            if "nlp" in c:
                extra += (
                    f", -log10 p colluders {c['nlp'][0]:.1f} / {c['nlp'][1]:.1f}, best "
                    f"innocent {c['nlp'][2]:.1f}"
                )
            extra += f", decoded serial {c['serial']}" if "serial" in c else ""
            L.append(
                f"| {r['model']} | {c['method']} | {c['partner']} ({c['distance']}) | "
                f"{c['outcome']}{extra} |"
            )
    L.append("")

    # synthetic
    L.append("## Synthetic Gaussian channel (the decoders alone)\n")
    L.append(
        "z = a (2c - 1) + N(0, 1), no erasures, the first model's key; each trial one noise "
        "draw added to both the PRF owner's and the ECC serial's codeword (paired), read by the "
        "same statistics and decoder as above. Counts out of the trials.\n"
    )
    L.append(
        "| a | bit accuracy | trials | ML id, p <= 1e-6 (core) | ML id, p <= 2^-16 (core) | "
        "ML id, exact tail, p <= 1e-6 | ML id, exact tail, p <= 2^-16 | ML ranks true first | "
        "ML best wrong -log10 p, max (core / exact) | ECC decoded (Viterbi + CRC) | "
        "Viterbi path = true serial | ECC wrong (passing CRC) | ML over ECC book (p without "
        "guarantee) |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for s in synth:
        L.append(
            f"| {s['a']:g} | {100 * s['acc']:.1f} % | {s['trials']} | {s['id']} | "
            f"{s['id_crc_level']} | {s['id_exact']} | {s['id_exact_crc_level']} | {s['rank1']} | "
            f"{s['ml_wrong_max']:.1f} / {s['exact_wrong_max']:.1f} | {s['ecc_yes']} | "
            f"{s['ecc_viterbi_right']} | {s['ecc_wrong']} | {s['book_id']} |"
        )
    L.append("")
    stats = {
        "n": n,
        "ml_id": ml_id,
        "ml_id16": ml_id16,
        "ecc_yes": ecc_yes,
        "ml_exact": ml_exact,
        "ml_exact16": ml_exact16,
        "ml_rank1": ml_rank1,
        "ml_false": ml_false,
        "exact_false": exact_false,
        "worst_wrong": worst_wrong,
        "worst_exact_wrong": worst_exact_wrong,
        "ecc_wrong": outcomes.count("wrong"),
        "ecc_unreg": outcomes.count("unreg"),
        "ml_only": ml_only,
        "ecc_only": ecc_only,
        "mid": mid,
        "ml2_id": ml2_id,
        "ml_vs_ml2": ml_vs_ml2,
        "ml_vs_ecc": ml_vs_ecc,
        "n_ctrl": len(ctrl_ok),
        "ecc_only_exact": ecc_only_exact,
        "seeds": seeds_tot,
    }
    L[findings_at:findings_at] = findings(stats, results, dist, synth, mc)
    return "\n".join(L)


def findings(st: dict, results: list[dict], dist: dict, synth: list[dict], mc: list[dict]):
    """The headline numbers, as sentences built from what was measured in this run."""

    def cmp(a: int, b: int) -> str:
        return "as many as" if a == b else ("more than" if a > b else "fewer than")

    n = st["n"]
    L = ["## In short (generated from this run's numbers)\n"]
    L.append(
        f"- **Attacked copies** ({n} model x attack cells): registry ML identifies "
        f"**{st['ml_id']}**, the ECC decodes **{st['ecc_yes']}** ({cmp(st['ecc_yes'], st['ml_id'])}"
        f" ML); ML only: {len(st['ml_only'])}, ECC only: {len(st['ecc_only'])}"
        + (
            f" (ML with an exact soft tail, same copies, identifies {st['ecc_only_exact']} of "
            "those)"
            if st["ecc_only"]
            else ""
        )
        + f"; ML with the exact soft tail identifies {st['ml_exact']} in all. Control: "
        f"ML on a second owner's copy identifies {st['ml2_id']} / {st['n_ctrl']} and differs from "
        f"the first ML copy in {st['ml_vs_ml2']} cells (ML vs ECC: {st['ml_vs_ecc']})"
        + (
            ": a difference of that size is copy-to-copy variation, not the method."
            if st["ml_vs_ml2"] >= st["ml_vs_ecc"]
            else "."
        )
        + f" {st['mid']} of the {2 * n} ML and ECC copies read between 75 and 95 % raw bit "
        "accuracy, where a decoder's strength decides"
        + (
            "; the others read nearly clean or near chance, where every decoder succeeds or fails."
            if st["mid"] < 0.25 * 2 * n
            else "."
        )
    )
    sd = st.get("seeds")
    if sd:
        L.append(
            f"- **Mid-range attacks under more noise seeds** ({sd['n']} readings per method): "
            f"registry ML {sd['ml']} (control copy {sd['ml2']}), ML with the exact soft tail "
            f"{sd['ex']}, ECC {sd['ecc']} ({sd['wrong']} wrong serials with a passing CRC)."
        )
    L.append(
        f"- **False accusations on them**: ML {st['ml_false']} (largest innocent -log10 p "
        f"{st['worst_wrong']:.1f}, against the {NLOG_THRESHOLD:.0f} needed); ECC "
        f"{st['ecc_wrong']} wrong registered serials with a passing CRC (+ {st['ecc_unreg']} on "
        "unregistered serials)."
    )
    tot = {k: sum(s[k] for s in synth) for k in synth[0] if k not in ("a", "acc")}
    L.append(
        f"- **Synthetic Gaussian channel** ({len(synth)} amplitudes x {synth[0]['trials']} paired "
        f"trials = {tot['trials']}): ECC {tot['ecc_yes']}, core ML {tot['id']} at 1e-6 "
        f"({tot['id_crc_level']} at the CRC's 2^-16), ML with an exact soft tail {tot['id_exact']} "
        f"at 1e-6 ({tot['id_exact_crc_level']} at 2^-16); plain ML decoding ranks the true owner "
        f"first in {tot['rank1']}, Viterbi's path is the true serial in {tot['ecc_viterbi_right']}."
        + (
            " What separates ML from the ECC there is the accusation test, not the decoding: the "
            "random code's ML decoder is the stronger decoder."
            if tot["rank1"] >= tot["ecc_viterbi_right"]
            else ""
        )
    )
    mc0 = next((r for r in mc if r["a"] == 0.0), None)
    if mc0:
        rate = (mc0["wrong"] + mc0["unreg"]) / mc0["trials"]
        L.append(
            f"- **Guarantees**: ML names an innocent with probability <= {THRESHOLD:g} per reading "
            "(an exact bound, Bonferroni over the owners); the ECC's only check is the CRC: "
            f"Monte Carlo on pure noise {mc0['wrong'] + mc0['unreg']} passing CRCs in "
            f"{mc0['trials']} decodes ({rate:.1e}; 2^-16 = {2.0**-16:.1e}) per decode, and a scan "
            "decodes once per key and pose tried: " + scan_line(results) + "."
        )
    e = dist[ECC_BOOK]
    r = min((v for k, v in dist.items() if k != ECC_BOOK), key=lambda v: v["min"])
    L.append(
        f"- **Distances**: min pairwise distance {e['min']} in the ECC book vs {r['min']} in the "
        f"PRF books (1000 codewords each; the smallest over the models' keys); on an unattacked "
        f"copy read perfectly, the nearest wrong owner scores -log10 p = {e['nlp_at_min']:.2f} "
        f"(ECC book) and {r['nlp_at_min']:.2f} (PRF book) after Bonferroni"
        + (
            ": neither comes near a false accusation"
            if max(e["nlp_at_min"], r["nlp_at_min"]) < NLOG_THRESHOLD
            else ""
        )
        + "; the structured book's distances are not binomial, so its p would be a number "
        "without a guarantee."
    )
    coll = [c for res in results for c in res["collusion"]]
    for m in ("ml", "ecc"):
        cs = [c for c in coll if c["method"] == m]
        if cs:
            outs = [c["outcome"] for c in cs]
            L.append(
                f"- **Averaging collusion, {m.upper()}** ({len(cs)} pairs): colluder named "
                f"{outs.count('colluder')}, innocent named {outs.count('innocent')}, nobody "
                f"{outs.count('none')}."
            )
    L.append("")
    return L


def scan_line(results: list[dict]) -> str:
    try:
        from meshmark.pipeline.config import Settings

        k = Settings.__dataclass_fields__["shortlist_k"].default
    except Exception:  # noqa: BLE001
        k = None
    poses = [r["unmarked"]["poses"] for r in results if r["unmarked"].get("poses")]
    if not k or not poses:
        return "n/a"
    worst = max(poses)
    per_scan = k * worst * 2.0**-ecc.CRC_BITS
    need = math.ceil(math.log2(k * worst / THRESHOLD))
    info = ecc.SERIAL_BITS + need + ecc.MEMORY
    return (
        f"with the scan's default shortlist of {k} assets and up to {worst} pose hypotheses, "
        f"{k * worst} decodes, ~{per_scan:.1e} false accusations per scan of an unmarked file, "
        f"against ML's {THRESHOLD:g} for the whole scan (its Bonferroni counts every pair). "
        f"Matching that would take a {need}-bit CRC, i.e. {info} input bits into the 64 channel "
        f"bits (a rate-{info / N_BITS:.2f} punctured code, far weaker; not measured here)"
    )


def header_info() -> dict:
    dirty = subprocess.run(
        ["git", "-C", str(common.REPO), "status", "--porcelain", "--", ".", ":!bench/payload"],
        capture_output=True,
        text=True,
    ).stdout.split("\n")
    changed = sorted({ln[3:] for ln in dirty if ln.strip()})
    return {
        "command": common.command_line(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "revision": common.git_revision(),
        "dirty": (f" plus uncommitted changes in {', '.join(changed)}" if changed else ""),
        "machine": common.machine(),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", default=",".join(common.MODEL_NAMES))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=5, help="collusion pairs per model and method")
    ap.add_argument(
        "--seeds", type=int, default=8, help="extra noise seeds for the mid-range attacks"
    )
    ap.add_argument("--synthetic", type=int, default=1000, help="trials per synthetic amplitude")
    ap.add_argument("--mc", type=int, default=600000, help="Monte Carlo decodes per amplitude")
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    common.models_dir()
    models = [m.strip() for m in args.models.split(",") if m.strip()]

    fails = ecc.self_test() + exact_tail_self_test()
    if fails:
        print("[bench/payload] Viterbi / code self-test FAILED:\n  " + "\n  ".join(fails))
        return 1
    print("[bench/payload] code and Viterbi self-test passed", flush=True)

    header = header_info()
    attack_ids = [paper.attack_id(a[1], a[2]) for a in paper.ATTACKS]
    t0 = time.perf_counter()
    results = {}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futs = {pool.submit(run_model, m, attack_ids, args.pairs, args.seeds): m for m in models}
        secret0 = paper._secret(models[0], N_BITS, PROFILE)
        b0 = books(secret0)
        # the ECC book's distances do not depend on the key (the mask cancels); the PRF book's do
        dist = {
            f"PRF (owner_codeword), {m} key": distance_report(
                books(paper._secret(m, N_BITS, PROFILE))["prf"]
            )
            for m in models
        }
        dist[ECC_BOOK] = distance_report(b0["ecc"])
        synth = synthetic(secret0, args.synthetic)
        print(f"[{time.perf_counter() - t0:6.0f}s] synthetic channel done", flush=True)
        mc = monte_carlo(secret0, args.mc)
        print(f"[{time.perf_counter() - t0:6.0f}s] Monte Carlo done", flush=True)
        for fut in as_completed(futs):
            r = fut.result()
            results[r["model"]] = r
            print(
                f"[{time.perf_counter() - t0:6.0f}s] {r['model']}: {r['t_total']:.0f} s", flush=True
            )
            for aid, row in r["attacks"].items():
                ml, e = row["ml"], row["ecc"]
                print(
                    f"    {aid:40s} ML {ml.get('id')!s:5s} {ml.get('nlp_true', 0):5.1f} "
                    f"/{ml.get('nlp_wrong', 0):4.1f} acc {ml.get('acc', 0):.2f} | ECC "
                    f"{e.get('outcome')!s:5s} acc {e.get('acc', 0):.2f}",
                    flush=True,
                )
    header["wall"] = time.perf_counter() - t0
    text = render([results[m] for m in models], dist, synth, mc, header, args)
    print(text)
    if not args.no_write:
        Path(args.out).write_text(text + "\n")
        print(f"[bench/payload] wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
