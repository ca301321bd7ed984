"""Pictures of meshes without a display: an orthographic z-buffer rasteriser in numpy.

No GPU, no window system, no OpenGL: a forensic report is written on servers, and a software
renderer gives the same picture on every machine. Projection and shading are numpy; the fill is
one compiled loop (numba, as :mod:`meshmark.core.kernels`) over the faces and their bounding
boxes' pixel centres, keeping the nearest face per pixel (z-buffer). Faces are flat-shaded
(Lambert, two-sided, so a leak with flipped normals still looks solid) and the image is
supersampled 2x for smooth edges. Timings: bench/report/RESULTS.md.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")

BACKGROUND = np.array([1.0, 1.0, 1.0])
BASE_COLOUR = np.array([0.72, 0.74, 0.78])  # a neutral clay
LIGHT = np.array([-0.35, 0.55, 0.76])  # from the upper left, in front
AMBIENT = 0.22
SUPERSAMPLE = 2


@dataclass(frozen=True)
class View:
    """An orthographic camera: ``rotation`` (3, 3) world -> camera (rows: right, up, towards
    the viewer), ``centre`` (3,) the point drawn in the image's middle, ``extent`` the half-width
    (world units) that fills the image's shorter side."""

    rotation: np.ndarray
    centre: np.ndarray
    extent: float

    @classmethod
    def fitting(
        cls, *point_sets: np.ndarray, azimuth: float = 30.0, elevation: float = 20.0
    ) -> View:
        """A view that shows every set of (k, 3) points whole, looking down the third axis from
        ``azimuth`` degrees around the second axis and ``elevation`` degrees above."""
        a, e = np.radians(azimuth), np.radians(elevation)
        turn = np.array(
            [[np.cos(a), 0.0, -np.sin(a)], [0.0, 1.0, 0.0], [np.sin(a), 0.0, np.cos(a)]]
        )
        tilt = np.array(
            [[1.0, 0.0, 0.0], [0.0, np.cos(e), -np.sin(e)], [0.0, np.sin(e), np.cos(e)]]
        )
        rotation = tilt @ turn
        points = np.concatenate([np.asarray(p, np.float64) for p in point_sets])
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = (lo + hi) / 2.0
        projected = (points - centre) @ rotation.T
        extent = float(np.max(np.abs(projected[:, :2]))) * 1.04 or 1.0
        return cls(rotation, centre, extent)


@_jit
def _shade(camera, faces, light, ambient, out):
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        p0, p1, p2 = (
            camera[b, 0] - camera[a, 0],
            camera[b, 1] - camera[a, 1],
            camera[b, 2] - camera[a, 2],
        )
        q0, q1, q2 = (
            camera[c, 0] - camera[a, 0],
            camera[c, 1] - camera[a, 1],
            camera[c, 2] - camera[a, 2],
        )
        n0 = p1 * q2 - p2 * q1
        n1 = p2 * q0 - p0 * q2
        n2 = p0 * q1 - p1 * q0
        length = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        cos = abs(n0 * light[0] + n1 * light[1] + n2 * light[2]) / length if length > 0 else 0.0
        out[f] = ambient + (1.0 - ambient) * cos


def face_shading(camera: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) Lambert intensity in [AMBIENT, 1] of each face of camera-space vertices (n, 3)
    (two-sided; degenerate faces get the ambient term)."""
    out = np.empty(len(faces))
    _shade(
        np.ascontiguousarray(camera, np.float64),
        np.ascontiguousarray(faces, np.int64),
        LIGHT / np.linalg.norm(LIGHT),
        AMBIENT,
        out,
    )
    return out


@_jit
def _compose(face, lit, background, factor, out):
    """Average each ``factor`` x ``factor`` block of face ids' colours into one pixel."""
    height, width = out.shape[0], out.shape[1]
    share = 1.0 / (factor * factor)
    for j in range(height):
        for i in range(width):
            r = g = b = 0.0
            for dj in range(factor):
                for di in range(factor):
                    f = face[j * factor + dj, i * factor + di]
                    colour = background if f < 0 else lit[f]
                    r += colour[0]
                    g += colour[1]
                    b += colour[2]
            out[j, i, 0] = min(max(round(r * share * 255.0), 0.0), 255.0)
            out[j, i, 1] = min(max(round(g * share * 255.0), 0.0), 255.0)
            out[j, i, 2] = min(max(round(b * share * 255.0), 0.0), 255.0)


@_jit
def _rasterise(xy, depth, faces, width, height, best_depth, best_face):
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        xa, ya, xb, yb, xc, yc = xy[a, 0], xy[a, 1], xy[b, 0], xy[b, 1], xy[c, 0], xy[c, 1]
        twice_area = (xb - xa) * (yc - ya) - (xc - xa) * (yb - ya)
        if twice_area == 0.0:
            continue
        inv = 1.0 / twice_area
        # pixels whose centre (i + 0.5) lies in the triangle's box
        i0 = max(int(np.ceil(min(xa, xb, xc) - 0.5)), 0)
        i1 = min(int(np.floor(max(xa, xb, xc) - 0.5)), width - 1)
        j0 = max(int(np.ceil(min(ya, yb, yc) - 0.5)), 0)
        j1 = min(int(np.floor(max(ya, yb, yc) - 0.5)), height - 1)
        za, zb, zc = depth[a], depth[b], depth[c]
        for j in range(j0, j1 + 1):
            cy = j + 0.5
            for i in range(i0, i1 + 1):
                cx = i + 0.5
                # barycentric weights from edge functions over the signed area: >= 0 inside
                wa = ((xb - cx) * (yc - cy) - (xc - cx) * (yb - cy)) * inv
                wb = ((xc - cx) * (ya - cy) - (xa - cx) * (yc - cy)) * inv
                wc = 1.0 - wa - wb
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                z = wa * za + wb * zb + wc * zc
                k = j * width + i
                if z < best_depth[k]:
                    best_depth[k] = z
                    best_face[k] = f


def rasterise(
    xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, width: int, height: int
) -> np.ndarray:
    """(height, width) int64 image of the nearest face at each pixel centre (-1: none).

    ``xy`` (n, 2) pixel coordinates (x right, y down, pixel (i, j) covers [i, i+1) x [j, j+1)),
    ``depth`` (n,) distance from the viewer, ``faces`` (m, 3) int. One compiled pass over the
    faces, each over its box's pixels (numba; the numpy broadcast of every box's pixels it
    replaced took 6-9 s for 1.3M faces on this shared machine, this ~0.3 s).
    """
    best_depth = np.full(width * height, np.inf)
    best_face = np.full(width * height, -1, np.int64)
    _rasterise(
        np.ascontiguousarray(xy, np.float64),
        np.ascontiguousarray(depth, np.float64),
        np.ascontiguousarray(faces, np.int64),
        width,
        height,
        best_depth,
        best_face,
    )
    return best_face.reshape(height, width)


def render(
    vertices: np.ndarray,
    faces: np.ndarray,
    view: View,
    *,
    size: tuple[int, int] = (640, 560),
    face_colours: np.ndarray | None = None,
) -> np.ndarray:
    """(height, width, 3) uint8 picture of the mesh (``vertices`` (n, 3), ``faces`` (m, 3)) seen
    through ``view``; ``face_colours`` (m, 3) in [0, 1] (default a neutral clay), shaded."""
    width, height = size
    W, H = width * SUPERSAMPLE, height * SUPERSAMPLE
    camera = (np.asarray(vertices, np.float64) - view.centre) @ view.rotation.T
    pixels_per_unit = 0.5 * min(W, H) / view.extent
    xy = np.empty((len(camera), 2))
    xy[:, 0] = 0.5 * W + camera[:, 0] * pixels_per_unit
    xy[:, 1] = 0.5 * H - camera[:, 1] * pixels_per_unit
    faces = np.ascontiguousarray(faces, np.int64)
    face = rasterise(xy, -camera[:, 2], faces, W, H)
    shade = face_shading(camera, faces)
    if face_colours is None:
        lit = BASE_COLOUR[None, :] * shade[:, None]
    else:
        lit = np.asarray(face_colours, np.float64) * shade[:, None]
    image = np.empty((height, width, 3), np.uint8)
    _compose(face, np.ascontiguousarray(lit), BACKGROUND, SUPERSAMPLE, image)
    return image


def png_bytes(image: np.ndarray) -> bytes:
    """PNG file bytes of an (h, w, 3) uint8 image."""
    from matplotlib import image as mpimg

    out = io.BytesIO()
    mpimg.imsave(out, image, format="png")
    return out.getvalue()
