"""bench/paper/run.py with new keys of a given modulation (issue 10; bench/robustness/NOISE2.md).

``--modulation`` sets :data:`meshmark.core.robust.informed.DEFAULT` for the run (the workers are
forked and inherit it), so every robust key the benchmark makes is of that modulation; every
other argument is run.py's (give ``--out`` in a directory of its own: run.py writes its
results.json and PNG beside it).

    python bench/paper/noise2_paper.py --modulation antipodal --profiles robust --bits 64,256 \\
        --out bench/paper/noise2/antipodal/RESULTS.md
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    modulation = "qim"
    if "--modulation" in argv:
        i = argv.index("--modulation")
        modulation = argv[i + 1]
        del argv[i : i + 2]
    from meshmark.core.robust import informed

    if modulation not in informed.MODULATIONS:
        sys.exit(f"unknown modulation {modulation!r} ({', '.join(informed.MODULATIONS)})")
    informed.DEFAULT = modulation
    import run

    return run.main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
