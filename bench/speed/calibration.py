"""The QIM step's calibration against an earlier revision's: trials, time, step, robustness.

Same keys but the step (same secret, payload, cell table), on generated shapes (blob(5) with two
seeds, rounded_box) and bunny.ply (../shared/models), 64 and 256 bits, two secrets each, 60 dB.
For each key and each calibration: the trial embeddings it ran and its seconds; then three
owners' copies embedded with the key, each attacked by uniform noise of 0.5 % and 1 % (two seeds
each) and read blind-or-informed as the key says (`api.extract`), bit accuracy averaged: the
paired difference (this revision minus the earlier one) is what a change of step costs or buys.

    python bench/speed/calibration.py --before 2ed8679     # prints; nothing written
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import common  # noqa: E402
import numpy as np  # noqa: E402

OWNERS = ("a", "b", "c")
NOISE = ((0.005, 1), (0.005, 2), (0.01, 1), (0.01, 2))  # (level, seed)


def earlier_embedding(revision: str):
    """core/robust/embedding.py of ``revision``, loaded beside this tree's (same imports)."""
    source = subprocess.run(
        ["git", "show", f"{revision}:core/robust/embedding.py"],
        cwd=HERE.parent.parent, capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    path = Path(tempfile.mkdtemp(prefix="meshmark-calibration-")) / "earlier_embedding.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("earlier_embedding", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", required=True, help="the earlier revision (a commit)")
    args = ap.parse_args(argv)

    from meshmark.core import api
    from meshmark.core.hashing import owner_codeword
    from meshmark.core.keys import AssetKey
    from meshmark.core.metrics import bit_accuracy
    from meshmark.core.robust import embedding
    from meshmark.core.robust.analysis import PROFILE, own
    from meshmark.core.robust.key import key_params
    from meshmark.testing import attacks
    from meshmark.testing.shapes import blob, rounded_box

    before = earlier_embedding(args.before)
    meshes = {"blob(5, seed=1)": blob(5, seed=1), "blob(5, seed=2)": blob(5, seed=2),
              "rounded_box()": rounded_box(), "bunny": common.load_mesh("bunny")}  # fmt: skip
    counts = {"before": 0, "now": 0}

    def counted(tag, mark):
        def wrapped(*a, **k):
            counts[tag] += 1
            return mark(*a, **k)

        return wrapped

    before.mark = counted("before", before.mark)
    now_mark = embedding.mark
    rows = []
    print(f"before = {args.before}, now = {common.git_revision()}; load {common.machine()}")
    for name, mesh in meshes.items():
        analysis = own(api.analyze(mesh))
        for n_bits in (64, 256):
            for s in range(2):
                base = AssetKey(bytes([s + 11]) * 32, PROFILE, n_bits, key_params(analysis, n_bits))
                row = {"mesh": name, "bits": n_bits, "secret": s}
                for tag, module in (("before", before), ("now", embedding)):
                    counts[tag] = 0
                    if tag == "now":
                        embedding.mark = counted("now", now_mark)
                    t = time.perf_counter()
                    key = module.calibrate_key(analysis, base, 60.0)
                    row[f"{tag} s"] = time.perf_counter() - t
                    embedding.mark = now_mark
                    row[f"{tag} trials"] = counts[tag]
                    row[f"{tag} step"] = float(key.params["qim_step"])
                    accuracy = []
                    for owner in OWNERS:
                        bits = owner_codeword(key.secret, owner, n_bits)
                        marked = embedding.embed(analysis, key, bits, 60.0).vertices
                        copy = mesh.with_vertices(marked)
                        for level, seed in NOISE:
                            attacked = api.analyze(attacks.add_noise(copy, level, seed))
                            accuracy.append(bit_accuracy(bits, api.extract(attacked, key).bits))
                    row[f"{tag} accuracy"] = float(np.mean(accuracy))
                rows.append(row)
                print(f"{name} {n_bits} bits, secret {s}: trials {row['before trials']} -> "
                      f"{row['now trials']}, step now / before "
                      f"{row['now step'] / row['before step']:.4f}, bit accuracy "
                      f"{row['before accuracy']:.4f} -> {row['now accuracy']:.4f}",
                      flush=True)  # fmt: skip
    diff = np.array([r["now accuracy"] - r["before accuracy"] for r in rows])
    ratio = np.array([r["now step"] / r["before step"] for r in rows])
    for tag in ("before", "now"):
        trials = [r[f"{tag} trials"] for r in rows]
        print(f"{tag}: trials mean {np.mean(trials):.2f} (max {max(trials)}), bit accuracy "
              f"mean {np.mean([r[f'{tag} accuracy'] for r in rows]):.4f}")  # fmt: skip
    error = diff.std(ddof=1) / np.sqrt(len(diff))
    print(f"step now / before: median {np.median(ratio):.4f}, range {ratio.min():.4f}-"
          f"{ratio.max():.4f}; paired bit accuracy now - before: {diff.mean():+.4f} "
          f"(standard error {error:.4f}, {len(diff)} keys)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
