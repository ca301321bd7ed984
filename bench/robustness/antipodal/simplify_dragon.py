"""Dragon 256 bits under 90 % simplification: noise2.py's antipodal keys and copies (seeds from
the command line) read with and without their noise bias, to tell whether the bias fit is what
costs the owner's evidence there.

    MESHMARK_MODELS=/work/shared/models python bench/robustness/antipodal/simplify_dragon.py 0 1 2
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import noise2  # noqa: E402


def main() -> int:
    for seed in [int(s) for s in sys.argv[1:]]:
        rows = noise2.job("dragon", 256, seed, "antipodal", 58.42, 10, ("simplify 90 %",), True)
        print(seed, {r["variant"]: (round(r["attacks"]["simplify 90 %"]["owner"], 2),
                                    round(r["attacks"]["simplify 90 %"]["innocent"], 2))
                     for r in rows}, flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
