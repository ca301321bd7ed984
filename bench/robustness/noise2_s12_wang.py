"""scan.py (Wang et al.'s attacks through the product's scan) on a subset of its 64-bit rows, for
a quick before/after of a reading-side change on the same cached registrations and attacked
files (bench/robustness/NOISE2_S12.md). ``--attacks``: comma-separated row names of
``scan.ATTACKS_64``; every other argument is scan.py's.

    python bench/robustness/noise2_s12_wang.py --attacks "noise 2 %,noise 1 %" --models blob \\
        --bits 64 --seeds 2 --workers 1 --cache /tmp/wang-cache --out /tmp/w.md
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import scan  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--attacks" in argv:
        i = argv.index("--attacks")
        wanted = [a.strip() for a in argv[i + 1].split(",")]
        del argv[i : i + 2]
        unknown = [a for a in wanted if a not in scan.ATTACKS_64]
        if unknown:
            raise SystemExit(f"not a row of scan.ATTACKS_64: {unknown}")
        scan.ATTACKS_64[:] = [a for a in scan.ATTACKS_64 if a in wanted]
    return scan.main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
