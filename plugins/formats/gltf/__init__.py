"""glTF 2.0 (``.gltf`` with external or data-URI buffers, and ``.glb``).

Only POSITION data changes, with its accessor ``min``/``max``. The JSON is edited as the plain
dictionary it was parsed into, not round-tripped through pygltflib's dataclasses, because that
round trip adds default fields (``byteOffset: 0``, ``normalized: false``) and would change more
than positions; pygltflib supplies the component-type constants.

Rules
-----
- ``positions`` are world space: each mesh is placed by the node matrix (``matrix`` or TRS,
  parents applied) of its **first instance** in scene order; a mesh used by several nodes is
  marked once, in the frame of that first node. Meshes no node uses are left alone.
- Skins are ignored (the node transform is used); morph targets stay byte-for-byte.
- Quantised positions (KHR_mesh_quantization: BYTE/SHORT, normalised or not) are read through the
  node's dequantisation transform and written back in their component type, rounded and clamped.
- Points and lines primitives are not part of ``positions``/``faces`` and stay byte-for-byte;
  strips and fans are triangulated for ``faces`` only.
- Draco (KHR_draco_mesh_compression) primitives are decoded with DracoPy and re-encoded with
  the input's position quantisation (see :mod:`.draco`).
- meshopt-compressed bufferViews (EXT_ and KHR_meshopt_compression) are decoded on read; on
  write the views holding positions are re-encoded in the same mode, filter and codec version,
  every other compressed view keeps its bytes (see :mod:`.meshopt_views`).
- Sparse POSITION accessors and unknown required extensions raise
  :class:`UnsupportedFormatError` naming the feature.

Modules: :mod:`.container` (JSON, GLB chunks, buffers, extensions), :mod:`.accessors`
(typed buffer views), :mod:`.scene` (node transforms), :mod:`.geometry` (blocks of positions and
their triangles), :mod:`.draco`, :mod:`.meshopt_views`.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from meshmark.plugins.formats.base import (
    atomic_write_bytes,
    check_new_positions,
    check_sidecars,
    copy_sidecar,
)
from meshmark.plugins.formats.errors import CorruptFileError, UnsupportedFormatError
from meshmark.plugins.formats.gltf import draco, meshopt_views
from meshmark.plugins.formats.gltf.accessors import read_accessor, set_min_max, write_positions
from meshmark.plugins.formats.gltf.container import (
    GLB_MAGIC,
    check_version_and_extensions,
    glb_bytes,
    load_buffers,
    parse_glb,
    parse_json,
    placeholder_buffers,
)
from meshmark.plugins.formats.gltf.geometry import Block, collect_geometry
from meshmark.plugins.formats.gltf.scene import apply, to_local
from meshmark.plugins.formats.safety import check_counts, side_file_source, side_file_target

__all__ = ["GltfDocument", "GltfFormat", "read_accessor"]


@dataclass
class GltfDocument:
    """A loaded glTF or GLB file (see :class:`~meshmark.plugins.formats.base.MeshDocument`)."""

    path: Path
    positions: np.ndarray
    faces: np.ndarray
    gltf: dict
    buffers: list[bytes]
    is_glb: bool
    blocks: list[Block] = field(default_factory=list)
    format_name: str = "gltf"
    meshopt: meshopt_views.MeshoptBuffers | None = None  # set when buffers hold decoded views

    def write(self, out_path: Path, new_positions: np.ndarray) -> None:
        """Write a copy whose only differences are POSITION data and its accessor min/max.

        Parameters
        ----------
        out_path : Path
            Destination (``.glb`` or ``.gltf``, matching the input's container); atomic.
            External buffers are written, and external images copied, beside it.
        new_positions : (n, 3) float64
            New world-space positions, in the order of ``positions``.
        """
        out_path = Path(out_path)
        P = check_new_positions(new_positions, len(self.positions))
        gltf = json.loads(json.dumps(self.gltf))  # deep copy of plain JSON
        buffers = [bytearray(b) for b in self.buffers]
        for block in self.blocks:
            world_new = P[block.offset : block.offset + len(block.local)]
            local_new = to_local(block.local, block.world, world_new, self._world(block))
            if block.draco is None:
                write_positions(gltf, buffers, block.accessor, block.local, local_new)
            else:
                self._check_draco_buffer(block)
                draco.write_positions(gltf, buffers, block.accessor, block.draco, local_new)
        stored = self.buffers
        if self.meshopt is not None:
            stored, decoded = self.meshopt.stored, buffers
            buffers = meshopt_views.encode(gltf, self.meshopt, self.buffers, decoded)
            for block in self.blocks:  # bounds of what decoders see after re-encoding
                if block.draco is None and self.meshopt.holds(gltf, block.accessor):
                    accessor = gltf["accessors"][block.accessor]
                    set_min_max(accessor, read_accessor(gltf, decoded, block.accessor))
        self._write_files(out_path, gltf, buffers, stored)

    def _check_draco_buffer(self, block: Block) -> None:
        """Refuse to splice Draco data into a buffer meshopt views decode into."""
        view = self.gltf["bufferViews"][block.draco.extension["bufferView"]] if block.draco else {}
        if self.meshopt is not None and view.get("buffer") in self.meshopt.targets:
            raise UnsupportedFormatError(
                "Draco data shares a buffer with decoded meshopt views; cannot rewrite it"
            )

    def _world(self, block: Block) -> np.ndarray:
        return self.positions[block.offset : block.offset + len(block.local)]

    def _write_files(
        self, out_path: Path, gltf: dict, buffers: list[bytearray], stored: list[bytes]
    ) -> None:
        """The file, and beside it external buffers that changed and external images.

        ``stored`` are the input's buffers as read from disk: an unchanged one is copied.
        """
        src_dir, out_dir = self.path.parent, out_path.parent
        # Every destination is planned (and refused if it leaves out_dir) before any write.
        writes: list[tuple[Path, bytes]] = []
        copies: list[tuple[Path, Path]] = []
        placeholders = self.meshopt.placeholders if self.meshopt is not None else set()
        for i, buf in enumerate(gltf.get("buffers", [])):
            uri = buf.get("uri")
            if uri is None:
                if i in placeholders or (i == 0 and self.is_glb):
                    continue  # no data (meshopt fallback), or the GLB BIN chunk
                raise UnsupportedFormatError(f"buffer {i} has no uri in a .gltf file")
            if uri.startswith("data:"):
                head = uri.split(",", 1)[0]
                buf["uri"] = head + "," + base64.b64encode(bytes(buffers[i])).decode("ascii")
                continue
            target = side_file_target(out_dir, unquote(uri))
            if bytes(buffers[i]) == stored[i]:
                source = side_file_source(src_dir, unquote(uri))
                if source is not None:
                    copies.append((source, target))
                continue
            name = Path(unquote(uri))
            own = name.name.startswith(f"{self.path.stem}.")  # m.bin, m.fallback.bin of m.gltf
            if not (own and out_path.stem == self.path.stem):
                # A changed buffer is this copy's own: keep its name only if it is named after
                # the model and the copy has the model's name (the OUTBOX layout). Otherwise
                # another copy in out_dir (another owner's, another model's reading the same
                # buffer file) would replace it, and the input's own is never overwritten.
                uri = str(name.with_name(f"{out_path.stem}_{name.name}").as_posix())
                buf["uri"] = uri
                target = side_file_target(out_dir, uri)
            if target.resolve() == (src_dir / name).resolve():
                raise UnsupportedFormatError(f"the copy's buffer {uri!r} would replace the input's")
            writes.append((target, bytes(buffers[i])))
        for image in gltf.get("images", []):
            uri = image.get("uri")
            if uri and not uri.startswith("data:"):
                source = side_file_source(src_dir, unquote(uri))
                if source is not None:
                    copies.append((source, side_file_target(out_dir, unquote(uri))))
        check_sidecars(copies)
        for target, data in writes:
            atomic_write_bytes(target, data)
        for source, target in copies:
            copy_sidecar(source, target)
        if self.is_glb:
            atomic_write_bytes(out_path, glb_bytes(gltf, buffers, 0 in placeholders))
            return
        indent = 2 if b"\n" in self._source_json_sample() else None
        text = json.dumps(gltf, indent=indent, ensure_ascii=False)
        atomic_write_bytes(out_path, text.encode("utf-8"))

    def _source_json_sample(self) -> bytes:
        with open(self.path, "rb") as handle:
            return handle.read(4096)


def _check_images(gltf: dict, folder: Path) -> None:
    """Refuse, at read time, image files a copy could not take safely (see ``safety``)."""
    for image in gltf.get("images", []):
        uri = image.get("uri") if isinstance(image, dict) else None
        if isinstance(uri, str) and not uri.startswith("data:"):
            side_file_source(folder, unquote(uri))


class GltfFormat:
    """glTF 2.0 reader (``.gltf``, ``.glb``)."""

    name: str = "gltf"
    suffixes: tuple[str, ...] = (".gltf", ".glb")

    def read(self, path: Path) -> GltfDocument:
        """Parse ``path`` and decode every triangle primitive's positions into world space."""
        path = Path(path)
        data = path.read_bytes()
        is_glb = data[:4] == GLB_MAGIC
        if is_glb:
            gltf, bin_chunk = parse_glb(data)
        else:
            gltf, bin_chunk = parse_json(data), None
        check_version_and_extensions(gltf)
        compressed = meshopt_views.used(gltf)
        buffers = load_buffers(gltf, bin_chunk, path.parent, placeholders=compressed)
        state = None
        if compressed:
            empty = placeholder_buffers(gltf, bin_chunk)
            buffers, state = meshopt_views.decode(gltf, buffers, empty)
        _check_images(gltf, path.parent)
        blocks, faces = collect_geometry(gltf, buffers)
        if not blocks:
            raise CorruptFileError("no triangle mesh with POSITION data in any scene node")
        positions = np.vstack([apply(b.world, b.local) for b in blocks])
        check_counts(len(positions), len(faces))
        return GltfDocument(path, positions, faces, gltf, buffers, is_glb, blocks, meshopt=state)
