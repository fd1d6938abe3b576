"""Triangle mesh files (OBJ, PLY, and whatever else trimesh reads) with validation.

* **OBJ** is read by a small parser here, with Mitsuba's semantics: every ``v`` line is a vertex (in
  file order, nothing merged, unreferenced vertices kept), every ``f`` line with n >= 3 corners is a
  triangle fan ``(0, i, i+1)``; negative (relative) indices are allowed; ``vt``/``vn`` are ignored
  (jaxray shades with face normals). Errors carry the line number.
* **PLY** and other formats go through ``trimesh.load(path, process=False, force="mesh")``; a PLY must
  hold triangles only (trimesh would silently split quads; we check the declared face count).

Every loader ends in :func:`validate_mesh`: finite vertices, (F, 3) integer faces in range, at least
one face. Zero-area faces are kept (the tracer never hits them) unless ``repair=True``.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import SceneError

log = logging.getLogger("jaxray.scene")

MESH_FORMATS = (".obj", ".ply", ".stl", ".off")
#: OBJ statements that carry nothing jaxray uses (Mitsuba ignores them too).
_OBJ_IGNORED = (
    "vt",
    "vn",
    "vp",
    "o",
    "g",
    "s",
    "usemtl",
    "mtllib",
    "l",
    "p",
    "lod",
    "bevel",
    "c_interp",
    "d_interp",
    "shadow_obj",
    "trace_obj",
    "usemap",
    "maplib",
    "mg",
)


@dataclass(frozen=True)
class MeshData:
    vertices: np.ndarray  # (V, 3) float32, object space
    faces: np.ndarray  # (F, 3) int32
    #: Number of zero-area faces removed by ``repair=True`` (0 otherwise).
    removed_degenerate: int = 0


def load_mesh(
    path: str | os.PathLike, *, repair: bool = False, where: str | None = None
) -> MeshData:
    """Read and validate a triangle mesh file. ``where`` prefixes errors (e.g. ``scene.yaml: shapes[0]``)."""
    path = Path(path)
    ctx = f"{where}: " if where else ""
    if not path.exists():
        raise SceneError(f"{ctx}mesh file {path} does not exist")
    if not path.is_file():
        raise SceneError(f"{ctx}mesh file {path} is not a regular file")
    ext = path.suffix.lower()
    if ext not in MESH_FORMATS:
        raise SceneError(
            f"{ctx}mesh file {path} has extension {ext or '(none)'!r}; expected one of {MESH_FORMATS}"
        )
    try:
        if ext == ".obj":
            vertices, faces = _read_obj(path, ctx)
        else:
            vertices, faces = _read_trimesh(path, ext, ctx)
    except OSError as e:  # permissions, I/O errors
        raise SceneError(f"{ctx}{path}: cannot read mesh file: {e.strerror or e}") from None
    return validate_mesh(vertices, faces, where=f"{ctx}{path}", repair=repair)


def validate_mesh(vertices, faces, *, where: str, repair: bool = False) -> MeshData:
    """Check and convert (V, 3) vertices / (F, 3) faces; raise :class:`SceneError` naming ``where``."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SceneError(
            f"{where}: vertices are not numeric ({e}); expected a (V, 3) array"
        ) from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"{where}: vertices have shape {v.shape}; expected (V, 3)")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise SceneError(
            f"{where}: {int(bad.sum())} vertices are NaN or infinite (first: vertex {i} = "
            f"{v[i].tolist()}); expected finite coordinates"
        )
    if np.abs(v).max(initial=0.0) > np.finfo(np.float32).max:
        raise SceneError(f"{where}: vertex coordinates overflow float32")
    try:
        f = np.asarray(faces)
    except (TypeError, ValueError):
        f = np.asarray(None)  # ragged lists: reported as a bad shape below
    if f.size == 0:
        raise SceneError(f"{where}: mesh is empty (no faces); expected at least one triangle")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype == object:
        n = f.shape[1] if f.ndim == 2 else "?"
        raise SceneError(
            f"{where}: faces have shape {f.shape} ({n} indices per face); expected triangles, (F, 3)"
        )
    if f.dtype.kind not in "iu":
        ok = f.dtype.kind == "f" and np.isfinite(f).all() and (f == np.round(f)).all()
        if not ok or np.abs(f).max() >= 2**62:
            raise SceneError(f"{where}: face indices have dtype {f.dtype}; expected integers")
    f = f.astype(np.int64)
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= len(v):
        k = int(np.argmax(((f < 0) | (f >= len(v))).any(axis=1)))
        raise SceneError(
            f"{where}: face {k} = {f[k].tolist()} has an index out of range; expected "
            f"0 <= index < {len(v)} (number of vertices)"
        )
    removed = 0
    if repair:
        a = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        keep = a > 0.0
        removed = int((~keep).sum())
        if removed:
            f = f[keep]
            log.info("%s: repair removed %d degenerate (zero-area) faces", where, removed)
            if len(f) == 0:
                raise SceneError(f"{where}: every face is degenerate (zero area); mesh is empty")
    return MeshData(v.astype(np.float32), f.astype(np.int32), removed)


# ---------------------------------------------------------------------------------------- OBJ
def _read_obj(path: Path, ctx: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        raw_bytes = path.read_bytes()
    except OSError as e:
        raise SceneError(f"{ctx}{path}: cannot read mesh file: {e.strerror}") from None
    if b"\x00" in raw_bytes:
        raise SceneError(
            f"{ctx}{path}: not a text OBJ file (it contains NUL bytes); expected OBJ text"
        )
    try:
        text = raw_bytes.decode("utf-8")
    except UnicodeDecodeError:
        text = raw_bytes.decode("latin-1")  # e.g. accented comments; statements are ASCII anyway
    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise SceneError(
                    f"{ctx}{path}:{lineno}: vertex line {raw.strip()!r}; expected 'v x y z'"
                )
            try:
                verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
            except ValueError:
                raise SceneError(
                    f"{ctx}{path}:{lineno}: vertex line {raw.strip()!r}; expected 3 numbers"
                ) from None
        elif key == "f":
            idx = []
            for tok in parts[1:]:
                s = tok.split("/", 1)[0]
                try:
                    i = int(s)
                except ValueError:
                    raise SceneError(
                        f"{ctx}{path}:{lineno}: face corner {tok!r}; expected an integer index "
                        "(v, v/vt, v//vn or v/vt/vn)"
                    ) from None
                if i == 0:
                    raise SceneError(
                        f"{ctx}{path}:{lineno}: face index 0; OBJ indices start at 1 "
                        "(or are negative, relative to the last vertex)"
                    )
                i = i - 1 if i > 0 else len(verts) + i
                if not 0 <= i < len(verts):
                    raise SceneError(
                        f"{ctx}{path}:{lineno}: face index {s} refers to vertex {i + 1}, but only "
                        f"{len(verts)} vertices are defined before this line"
                    )
                idx.append(i)
            if len(idx) < 3:
                raise SceneError(
                    f"{ctx}{path}:{lineno}: face with {len(idx)} corners; expected a polygon with "
                    "at least 3 (triangles, or polygons split as fans)"
                )
            faces += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
        elif key in _OBJ_IGNORED:
            continue  # texture coords, normals, groups, materials, display hints: not used
        else:
            raise SceneError(
                f"{ctx}{path}:{lineno}: unsupported OBJ statement {key!r}; expected v and f "
                f"(ignored: {', '.join(_OBJ_IGNORED)}); free-form geometry is not supported "
                "(is this an OBJ file?)"
            )
    if not faces:
        raise SceneError(
            f"{ctx}{path}: mesh is empty ({len(verts)} vertices, no faces); "
            "expected at least one 'f' line"
        )
    return np.asarray(verts, np.float64), np.asarray(faces, np.int64)


# ---------------------------------------------------------------------------------------- PLY etc.
def _ply_face_count(path: Path) -> int | None:
    """Declared ``element face N`` from a PLY header (None when there is none)."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    for line in head[:end].decode("ascii", "replace").splitlines():
        p = line.split()
        if len(p) == 3 and p[0] == "element" and p[1] == "face":
            try:
                return int(p[2])
            except ValueError:
                return None
    return 0


def _read_trimesh(path: Path, ext: str, ctx: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if ext == ".ply":
        with open(path, "rb") as fh:
            magic = fh.read(4)
        if not magic.startswith(b"ply"):
            raise SceneError(
                f"{ctx}{path}: not a PLY file (starts with {magic!r}); expected the 'ply' header"
            )
    try:
        m = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # noqa: BLE001 (trimesh raises many types; all mean "unreadable")
        raise SceneError(
            f"{ctx}{path}: cannot read as {ext[1:].upper()} mesh ({type(e).__name__}: {e}); "
            "expected a triangle mesh file"
        ) from None
    v = np.asarray(getattr(m, "vertices", np.zeros((0, 3))))
    f = np.asarray(getattr(m, "faces", np.zeros((0, 3), np.int64)))
    if ext == ".ply":
        declared = _ply_face_count(path)
        if declared is not None and declared != len(f):
            raise SceneError(
                f"{ctx}{path}: header declares {declared} faces but they make {len(f)} triangles: "
                "the file has non-triangle faces; expected triangles only (triangulate it first)"
            )
    return v, f
