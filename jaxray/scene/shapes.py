"""Built-in shape meshes (Mitsuba's rectangle and cube, a tessellated sphere) and 4x4 transforms.

All transforms are float64 4x4 matrices acting on column vectors (``p' = M @ [p, 1]``). A list of
transforms is composed *in order of application*: ``compose([A, B])`` is ``B @ A`` (apply A first),
the way Mitsuba reads ``<transform>`` children.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .._errors import SceneError


# ---------------------------------------------------------------------------------------- transforms
def translate(v) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = np.asarray(v, np.float64)
    return m


def scale(v) -> np.ndarray:
    s = np.broadcast_to(np.asarray(v, np.float64), (3,))
    return np.diag([s[0], s[1], s[2], 1.0])


def rotate(axis, angle_deg: float) -> np.ndarray:
    """Right-handed rotation by ``angle_deg`` degrees about ``axis`` (Mitsuba's ``rotate``)."""
    a = np.asarray(axis, np.float64)
    big = np.max(np.abs(a)) if a.size else 0.0
    if not np.isfinite(big) or big == 0.0:
        raise SceneError(f"rotation axis {a.tolist()} has zero length")
    a = a / big  # (the norm of a tiny axis such as (0, 1e-296, 0) underflows to 0)
    x, y, z = a / np.linalg.norm(a)
    t = np.deg2rad(angle_deg)
    c, s = np.cos(t), np.sin(t)
    C = 1.0 - c
    m = np.eye(4)
    m[:3, :3] = [
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ]
    return m


def lookat(origin, target, up) -> np.ndarray:
    """Mitsuba's ``look_at``: camera space +z toward ``target``, +y along ``up``, +x = up x dir (left)."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(target, np.float64) - o
    dn = np.linalg.norm(d)
    if dn == 0.0:
        raise SceneError(f"lookat: origin and target are the same point {o.tolist()}")
    d = d / dn
    left = np.cross(np.asarray(up, np.float64), d)
    ln = np.linalg.norm(left)
    if ln < 1e-12:
        raise SceneError(f"lookat: up {list(up)} is parallel to the view direction {d.tolist()}")
    left = left / ln
    new_up = np.cross(d, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, o
    return m


def compose(transforms: Iterable[np.ndarray]) -> np.ndarray:
    """Compose in order of application: the first listed transform is applied first."""
    m = np.eye(4)
    for t in transforms:
        m = np.asarray(t, np.float64) @ m
    return m


def transform_points(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 affine/projective ``m`` to (N, 3) points in float64; return float32."""
    p = np.asarray(points, np.float64)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # callers check finiteness
        h = p @ m[:3, :3].T + m[:3, 3]
        if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
            h = h / (p @ m[3, :3] + m[3, 3])[:, None]
        h[np.abs(h) > np.finfo(np.float32).max] = np.inf
        return h.astype(np.float32)


# ---------------------------------------------------------------------------------------- meshes
def rectangle() -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba's rectangle: [-1, 1]^2 at z = 0, front face (winding normal) +z. 4 vertices, 2 triangles."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
    f = np.array([[0, 1, 2], [2, 3, 0]], np.int32)
    return v, f


def cube() -> tuple[np.ndarray, np.ndarray]:
    """[-1, 1]^3 with outward winding normals: 24 vertices (4 per side, like Mitsuba's), 12 triangles."""
    verts, faces = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            # (u, v, n) right-handed so that u x v = sign * e_axis.
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            w = np.cross(n, u)
            base = len(verts)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(n + a * u + b * w)
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.asarray(verts, np.float32), np.asarray(faces, np.int32)


def sphere(center=(0.0, 0.0, 0.0), radius: float = 1.0, subdivisions: int = 3):
    """Icosphere: 20 * 4**subdivisions triangles with outward winding, vertices exactly on the sphere."""
    if not (0 <= int(subdivisions) <= 7):
        raise SceneError(f"sphere subdivisions {subdivisions}; expected an integer in [0, 7]")
    t = (1.0 + 5.0**0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]  # fmt: skip
    verts = [np.asarray(p, np.float64) / np.linalg.norm(p) for p in v]
    faces = f
    for _ in range(int(subdivisions)):
        cache: dict[tuple[int, int], int] = {}
        new = []
        for a, b, c in faces:
            ab, bc, ca = (_midpoint(verts, cache, i, j) for i, j in ((a, b), (b, c), (c, a)))
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    vv = np.asarray(verts) * float(radius) + np.asarray(center, np.float64)
    return vv.astype(np.float32), np.asarray(faces, np.int32)


def _midpoint(verts: list, cache: dict, i: int, j: int) -> int:
    """Index of the (cached) unit-sphere midpoint of edge (i, j), appended to ``verts`` if new."""
    key = (min(i, j), max(i, j))
    if key not in cache:
        p = verts[i] + verts[j]
        verts.append(p / np.linalg.norm(p))
        cache[key] = len(verts) - 1
    return cache[key]


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised winding normals (v1 - v0) x (v2 - v0), float64."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
