"""Same-output check of a change to the scan: every suspect of a ``crawl.py`` work directory
scanned in-process by the tree this interpreter imports, each result's JSON (``to_dict`` less
the audit id, which counts the audit log's rows) written one line per suspect, with the CPU
per file of the whole scan and of its blind key tests (``api.detect``) per kind. Run it with
two trees' interpreters on two copies of the home and compare the files byte for byte
(bench/scan/BLIND_COST.md).

    python bench/scan/crawl_ab.py WORK/manifest.json HOME_COPY OUT.jsonl
"""

import json
import sys
import time

from meshmark.core import api
from meshmark.pipeline import crawl
from meshmark.pipeline import scan as scan_mod
from meshmark.pipeline.config import load_settings


def main() -> int:
    with open(sys.argv[1]) as f:
        manifest = json.load(f)
    home, out = sys.argv[2], sys.argv[3]
    settings = load_settings(home=home, environ={})
    repo = crawl.open_crawl_repository(settings)
    detect = api.detect
    blind = [0.0]

    def timed(*args, **kwargs):
        t = time.process_time()
        try:
            return detect(*args, **kwargs)
        finally:
            blind[0] += time.process_time() - t

    scan_mod.api.detect = timed  # type: ignore[assignment]
    scan_mod.scan_file(manifest["suspects"][0]["file"], settings=settings, repo=repo)  # warm-up
    blind[0] = 0.0
    per_kind: dict[str, list[float]] = {}
    t0 = time.process_time()
    with open(out, "w") as f:
        for s in manifest["suspects"]:
            b0, c0 = blind[0], time.process_time()
            result = scan_mod.scan_file(s["file"], settings=settings, repo=repo).to_dict()
            result.pop("audit_id", None)
            f.write(json.dumps(result, sort_keys=True) + "\n")
            kind = per_kind.setdefault(s["kind"], [0, 0.0, 0.0])
            kind[0] += 1
            kind[1] += blind[0] - b0
            kind[2] += time.process_time() - c0
    total = time.process_time() - t0
    n = len(manifest["suspects"])
    repo.close()
    print(json.dumps({
        "files": n, "cpu_ms_per_file": round(1000 * total / n, 1),
        "blind_ms_per_file": round(1000 * blind[0] / n, 1),
        "blind_ms_per_kind": {k: round(1000 * v[1] / v[0], 1) for k, v in per_kind.items()},
        "total_ms_per_kind": {k: round(1000 * v[2] / v[0], 1) for k, v in per_kind.items()},
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
