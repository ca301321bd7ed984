"""bench/paper/run.py with the weight grid of revision 2ed8679 (statistics.quantised_weights
before 650e6e4) patched in: the "before" run of bench/paper/grid/RESULTS.md.

    python bench/paper/grid/old_grid_run.py --profiles robust --jobs 1 --out /tmp/before/RESULTS.md
"""
import runpy
import sys

import numpy as np

import meshmark.core.statistics as st


def quantised_weights(z):
    steps = max(1, min(64, 2048 // max(len(z), 1)))
    w = np.minimum(np.abs(z), st.SOFT_WEIGHT_CLIP)
    return np.rint(w * (steps / st.SOFT_WEIGHT_CLIP)).astype(np.int64)

st.quantised_weights = quantised_weights
sys.argv = ["bench/paper/run.py"] + sys.argv[1:]
runpy.run_path("bench/paper/run.py", run_name="__main__")
