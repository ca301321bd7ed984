"""The ``paper`` profile: the seed paper's scheme (Kuo et al. 2009), kept as a reference.

Its own pieces: 3D moments of each neighbourhood (:mod:`.moments`), the two planes and the edge
strength (:mod:`.edges`), ring neighbourhoods (:mod:`.topology`), the ES hash table and its DES
permutation (:mod:`.hashing`); the profile itself (:mod:`.profile`). docs/PAPER.md restates the
equations the modules cite.
"""

from meshmark.core.paper.profile import (
    DEFAULTS,
    PROFILE,
    SCHEMA,
    STRENGTH_RANGE,
    STRENGTH_STEPS,
    PaperAnalysis,
    analyze,
    carrier_bits,
    create_key,
    detect,
    embed,
    extract,
    key_params,
    mark,
    predict_omitted,
    read_key,
    smallest_move,
)

__all__ = [
    "DEFAULTS",
    "PROFILE",
    "SCHEMA",
    "STRENGTH_RANGE",
    "STRENGTH_STEPS",
    "PaperAnalysis",
    "analyze",
    "carrier_bits",
    "create_key",
    "detect",
    "embed",
    "extract",
    "key_params",
    "mark",
    "predict_omitted",
    "read_key",
    "smallest_move",
]
