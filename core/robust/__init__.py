"""The default profile: keyed lattice cells in a canonical pose, each cell's surface offset along
its normal moved a quarter step either way of the original's (antipodal keys, new keys' default)
or onto a QIM lattice (keys asked for with ``modulation = "qim"``, and every key before schema 5).

What it keeps from the paper: a keyed assignment of carriers to bits, many carriers voting per bit,
blind extraction with a key whose synchronisation data is computed from the original (the paper's K;
here the original's canonical pose and its table of usable cells). What it replaces, and why, is
recorded in docs/DESIGN.md (the paper's own two-plane relation is the ``paper`` profile):

* **Synchronisation never uses the modulated quantity**: cells are the cubes of a keyed lattice in
  the canonical frame, where rotation, translation and scale drop out (:mod:`.cells`,
  :mod:`meshmark.core.canonical`).
* **Many carriers per bit, spread over the surface**: the original's usable cells are dealt to the
  bits round robin in a keyed order (the cell table, part of the key: :mod:`.key`).
* **A cell's statistic is a surface integral**: the offset of the cell's surface patch along the
  patch normal the original had (:mod:`.cells`).
* **Antipodal or quantisation index modulation** of each cell's statistic with a keyed dither, at
  a step fixed per asset from the target SNR (:mod:`.embedding`, :mod:`.informed`).
* **Several poses are tried at extraction**, each a hypothesis counted in the Bonferroni
  correction (:mod:`.poses`, :mod:`.reading`).
* **Every owner is also scored as one of 2-4 colluders** who averaged their copies, the others'
  share taken out of the reading first, and the hypotheses counted in the correction
  (:mod:`.collusion`).

Known limits (bench/paper/RESULTS.md): uniform noise of 1 % of the mean radius and more at the
paper's SNR; 90 % simplification; a copy both cropped and re-posed or rescaled leaves no pose
that the suspect and the key alone recover.
"""

from meshmark.core.robust.analysis import PROFILE, RobustAnalysis, analyze
from meshmark.core.robust.cells import Reader, lattice_of, reader_of
from meshmark.core.robust.collusion import DEFAULT_COLLUDERS
from meshmark.core.robust.embedding import (
    EmbeddingPlan,
    calibrate_key,
    create_key,
    embed,
    embedding_plan,
    mark,
)
from meshmark.core.robust.evidence import CellReading, read_cells
from meshmark.core.robust.key import (
    DEFAULTS,
    LAYOUT,
    SCHEMA,
    key_params,
    read_key,
    stored_pose,
)
from meshmark.core.robust.poses import (
    original_frame_hypothesis,
    pose_count,
    pose_hypotheses,
    refinement_levels,
)
from meshmark.core.robust.reading import detect, extract, extract_all, read_pose

__all__ = [
    "DEFAULTS",
    "DEFAULT_COLLUDERS",
    "LAYOUT",
    "PROFILE",
    "SCHEMA",
    "CellReading",
    "EmbeddingPlan",
    "Reader",
    "RobustAnalysis",
    "analyze",
    "calibrate_key",
    "create_key",
    "detect",
    "embed",
    "embedding_plan",
    "extract",
    "extract_all",
    "key_params",
    "lattice_of",
    "mark",
    "original_frame_hypothesis",
    "pose_count",
    "pose_hypotheses",
    "read_key",
    "read_cells",
    "read_pose",
    "reader_of",
    "refinement_levels",
    "stored_pose",
]
