"""Helpers for tests, benchmarks and the demo: nothing in the product imports this package.

- :mod:`~meshmark.testing.shapes`: generated meshes (sphere, blob, boxes), so no file is needed.
- :mod:`~meshmark.testing.attacks`: the paper's attacks (noise, simplification, crop, scaling).
- :mod:`~meshmark.testing.meshlab_metrics`: Hausdorff distance through MeshLab.
- :mod:`~meshmark.testing.gltf`: glTF/GLB files assembled field by field.
"""
