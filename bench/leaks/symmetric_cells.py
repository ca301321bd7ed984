"""Which readings each cell of bench/leaks/run.py makes, and what the owner's key reads in each:
the real ``run_model`` (registry, marked copies, ``scan_file``), with the truth recorded and the
registration's readings traced.

    python bench/leaks/symmetric_cells.py l_bracket 0,1 [CASE-SUBSTRING,...]

Per case (only those whose name contains one of the substrings, if given; the rng still draws
every case, so the suspects are run.py's): the outcome, the RANSAC starts' nearest errors, and
per reading (registered.poses, in order) its error, the alignment's coverage and residual, and
the right owner's log10 p. Errors: the largest distance of the kept original vertices from where
the reading puts them, in RMS radii, the least over the original's stored symmetries.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from meshmark.core import robust
from meshmark.core.registration import align
from meshmark.pipeline import registered

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run  # noqa: E402

_record: list[np.ndarray] = []
_trace: dict[str, list] = {"poses": [], "reads": [], "starts": [], "ransac": []}
_similarity, _axis_scaled = run.similarity, run.axis_scaled
_poses, _detect, _candidates = registered.poses, robust.detect, align._candidates
_ransac = align.ransac.ransac


def _traced_ransac(*args, **kw):
    out = _ransac(*args, **kw)
    _trace["ransac"].append([(h.support, h.matrix) for h in out])
    return out


def _affine(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    M, *_ = np.linalg.lstsq(np.c_[before, np.ones(len(before))], after, rcond=None)
    T = np.eye(4)
    T[:3, :] = M.T
    return T


def _recording(f):
    def wrapped(mesh, rng):
        out = f(mesh, rng)
        _record.append(_affine(mesh.vertices, out.vertices))
        return out

    return wrapped


def _traced_poses(reference, alignments, *turned):
    out = _poses(reference, alignments, *turned)
    if _trace["poses"] and _trace["poses"][-1][0] is reference:  # the turned ones added
        _trace["poses"].pop()
    _trace["poses"].append((reference, list(out)))
    return out


def _traced_detect(analysis, key, codewords, n, *args, **kw):
    scores = _detect(analysis, key, codewords, n, *args, **kw)
    if kw.get("in_original_frame"):
        _trace["reads"].append({o: s.log10_false_alarm for o, s in scores.items()})
    return scores


def _traced_candidates(reference, suspect):
    out = _candidates(reference, suspect)
    _trace["starts"].append((reference, [m for _, m, _ in out], _trace["ransac"][:]))
    _trace["ransac"].clear()
    return out


def main(name: str, seeds: list[int], only: list[str]) -> None:
    run.similarity, run.axis_scaled = _recording(_similarity), _recording(_axis_scaled)
    registered.poses, robust.detect = _traced_poses, _traced_detect
    align._candidates = _traced_candidates
    align.ransac.ransac = _traced_ransac
    if os.environ.get("NOTURN"):  # main's readings: no part turned
        registered.turned = lambda *a: []
    if os.environ.get("FIXED_KEYS"):  # the same keys every run: paired before/after cells
        from meshmark.core.keys import AssetKey

        counter = iter(range(10**6))
        AssetKey.new_secret = staticmethod(
            lambda: np.random.default_rng(int(os.environ["FIXED_KEYS"]) * 1000
                                          + next(counter)).bytes(32))  # fmt: skip
    mesh = run.SHAPES[name]()
    V = mesh.vertices
    R = float(np.sqrt(np.mean(np.sum((V - V.mean(axis=0)) ** 2, axis=1))))
    scan_file = run.scan_file

    state: dict = {}
    for seed in seeds:
        cases = run.positive_cases([20, 30, 40, 50])
        wrapped_fns = []

        def wrap(case, fn):
            def f(*a):
                _record.clear()
                out = fn(*a)
                truth = np.eye(4)
                for T in _record:
                    truth = T @ truth
                state["truth"] = truth
                state["case"] = case
                state["suspect"] = out
                return out

            return f

        for case, fn in cases:
            wrapped_fns.append((case, wrap(case, fn)))
        negs = [(c, wrap(c, fn)) for c, fn in run.negative_cases()]
        run_cases, run_negs = run.positive_cases, run.negative_cases
        run.positive_cases = lambda crops, w=wrapped_fns: w
        run.negative_cases = lambda n=negs: n

        def scan(path, *, settings, repo):
            case = state["case"]
            if only and not any(s in case for s in only):
                return _Skipped()
            for v in _trace.values():
                v.clear()
            result = scan_file(path, settings=settings, repo=repo)
            report(case, result, state, V, R)
            return result

        run.scan_file = scan
        run.outcome = lambda result, a, o, _o=run.outcome: (
            {"verdict": "skip", "log10_p": None, "registered": False, "tests": 0, "ok": True}
            if isinstance(result, _Skipped) else _o(result, a, o))  # fmt: skip
        try:
            run.run_model(name, mesh, seed, 3, [20, 30, 40, 50])
        finally:
            run.positive_cases, run.negative_cases = run_cases, run_negs


class _Skipped:
    pass


def report(case: str, result, state: dict, V: np.ndarray, R: float) -> None:
    truth, suspect = state["truth"], state["suspect"]
    image = V @ truth[:3, :3].T + truth[:3, 3]
    unit = float(np.cbrt(abs(np.linalg.det(truth[:3, :3]))))
    kept = cKDTree(suspect.vertices).query(image)[0] < 0.02 * R * unit
    best = result.best
    print(f"== {case}: {result.verdict} best {None if best is None else best.owner_id} "
          f"log10p {None if best is None else round(best.score.log10_false_alarm, 1)} "
          f"tests {result.tests} kept {int(kept.sum())}", flush=True)  # fmt: skip
    if not kept.any():
        return
    for reference, readings in _trace["poses"]:
        starts = [m for r, ms, _ in _trace["starts"] if r is reference for m in ms]
        every = [(sup, m) for r, _, calls in _trace["starts"] if r is reference
                 for call in calls for sup, m in call]  # fmt: skip
        S = [np.eye(4), *registered.symmetries(reference)]

        def error(M: np.ndarray, S=S) -> float:
            back = image[kept] @ M[:3, :3].T + M[:3, 3]
            return min(float(np.max(np.linalg.norm(back @ s[:3, :3].T + s[:3, 3] - V[kept],
                                                    axis=1))) / R for s in S)  # fmt: skip

        near = sorted(error(m) for m in starts)[:3]
        ranked = sorted((error(m), sup) for sup, m in every)[:3]
        print(f"   reference r={reference.radius:.3f}: starts {len(starts)} nearest "
              f"{[round(e, 2) for e in near]}; RANSAC hypotheses {len(every)} nearest "
              f"{[(round(e, 2), sup) for e, sup in ranked]} (support of best "
              f"{max([sup for sup, _ in every], default=0)})")  # fmt: skip
        for i, (a, M) in enumerate(readings):
            print(f"   reading {i}: error {error(M):.3f} coverage {a.coverage:.2f} "
                  f"rmse {a.rmse:.4f} overlap {a.overlap:.2f}")  # fmt: skip
    for i, r in enumerate(_trace["reads"]):
        print(f"   read {i}: " + " ".join(f"{o} {p:.1f}" for o, p in sorted(r.items())))


if __name__ == "__main__":
    main(sys.argv[1], [int(s) for s in sys.argv[2].split(",")],
         sys.argv[3].split(",") if len(sys.argv) > 3 else [])  # fmt: skip
