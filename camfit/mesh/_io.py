"""Read and write triangle meshes as Wavefront OBJ and Stanford PLY files.

Small self-contained readers and writers (NumPy only):

- OBJ: ``v x y z [w | r g b]`` and ``f`` records (``i``, ``i/t``, ``i//n``,
  ``i/t/n``, negative indices counted back from the latest vertex); polygons
  are split into triangle fans; other records (``vt``, ``vn``, ``o``, ``g``,
  ``usemtl``, ``l`` …) are ignored.
- PLY: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``; the
  ``vertex`` element's ``x``, ``y``, ``z`` and the ``face`` element's
  ``vertex_indices`` (or ``vertex_index``) list are read, other properties and
  elements are skipped; polygons are split into triangle fans.

Writers keep float64 coordinates exactly (``%.17g`` in text, ``double`` in
binary PLY) and float32 ones as ``float``. Every error is a ``ValueError``
naming the file and the problem.

Why not trimesh or meshio (both were measured beside this reader): neither is a dependency of camfit's
(trimesh is the tests' independent reference), trimesh's import is several times longer than a read, a
malformed file raises a ``KeyError`` or ``IndexError`` from inside either library rather than one sentence
naming the file (what ``camfit mesh`` turns into exit code 2), meshio keeps quads as quads (the triangle fans
would stay here), and trimesh writes float32 PLY coordinates, where these writers keep float64 exactly.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._mesh import Mesh, make_mesh

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _fan(poly: list[int]) -> list[tuple[int, int, int]]:
    return [(poly[0], poly[i], poly[i + 1]) for i in range(1, len(poly) - 1)]


def _fan_array(counts: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Triangle fans of polygons given as counts and concatenated indices."""
    out = []
    pos = 0
    for c in counts.tolist():
        out.extend(_fan(flat[pos:pos + c].tolist()))
        pos += c
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


# ------------------------------------------------------------------------------------------- OBJ


def read_obj(path: str | os.PathLike) -> Mesh:
    """Read a Wavefront OBJ file (vertices and faces; polygons become triangle fans)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise ValueError(f"file {str(path)!r} cannot be read ({err.strerror or err}).") from err
    except UnicodeDecodeError:
        text = "\x00"
    if "\x00" in text:
        raise ValueError(f"file {str(path)!r} is not an OBJ file: it is binary, not UTF-8 text.")
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        tag = parts[0]
        if tag == "v":
            bad = f"file {str(path)!r} line {lineno}: a vertex needs three numbers, got {raw!r}."
            try:
                xyz = [float(x) for x in parts[1:4]]
            except ValueError as err:
                raise ValueError(bad) from err
            if len(xyz) != 3:
                raise ValueError(bad)
            verts.append(xyz)
        elif tag == "f":
            poly = []
            for tok in parts[1:]:
                try:
                    i = int(tok.split("/", 1)[0])
                except ValueError as err:
                    raise ValueError(f"file {str(path)!r} line {lineno}: bad face index {tok!r}.") from err
                if i == 0:
                    raise ValueError(f"file {str(path)!r} line {lineno}: face index 0 (OBJ counts from 1).")
                poly.append(i - 1 if i > 0 else len(verts) + i)
            if len(poly) < 3:
                raise ValueError(f"file {str(path)!r} line {lineno}: a face needs at least three vertices.")
            if min(poly) < 0:
                raise ValueError(f"file {str(path)!r} line {lineno}: face index before the first vertex.")
            tris.extend(_fan(poly))
    if not verts:
        raise ValueError(f"file {str(path)!r} holds no vertices (no 'v x y z' line): not an OBJ mesh.")
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"file {str(path)!r}: vertex {int(np.argmax(~np.all(np.isfinite(v), 1))) + 1} is not finite.")
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if t.size and (t.min() < 0 or t.max() >= v.shape[0]):
        raise ValueError(f"file {str(path)!r}: a face refers to a vertex that the file does not define.")
    return _checked(path, v, t)


def _checked(path: Path, v: np.ndarray, t: np.ndarray) -> Mesh:
    try:
        return make_mesh(v, t)
    except ValueError as err:
        raise ValueError(f"file {str(path)!r}: {err}") from err


def _fmt(dtype) -> str:
    return "%.9g" if np.dtype(dtype) == np.float32 else "%.17g"


def write_obj(path: str | os.PathLike, mesh: Mesh) -> None:
    """Write ``mesh`` as an OBJ file (``v`` and 1-based ``f`` records)."""
    v = np.asarray(mesh.vertices)
    fmt = _fmt(v.dtype)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("# written by camfit\n")
        if v.size:
            np.savetxt(fh, v, fmt=f"v {fmt} {fmt} {fmt}")
        if mesh.triangles.size:
            np.savetxt(fh, mesh.triangles + 1, fmt="f %d %d %d")


# ------------------------------------------------------------------------------------------- PLY


def _parse_ply_header(path: Path, data: bytes):
    if not data.startswith(b"ply"):
        raise ValueError(f"file {str(path)!r} is not a PLY file (it does not start with 'ply').")
    end = data.find(b"end_header")
    if end < 0:
        raise ValueError(f"file {str(path)!r}: the PLY header has no 'end_header' line.")
    nl = data.find(b"\n", end)
    body = nl + 1 if nl >= 0 else len(data)
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list]] = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        try:
            if parts[0] == "format":
                fmt = parts[1]
            elif parts[0] == "element":
                elements.append((parts[1], int(parts[2]), []))
            elif parts[0] == "property":
                if not elements:
                    raise ValueError
                if parts[1] == "list":
                    elements[-1][2].append(("list", parts[4], _PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]]))
                else:
                    elements[-1][2].append(("scalar", parts[2], _PLY_TYPES[parts[1]]))
            else:
                raise ValueError
        except (IndexError, KeyError, ValueError) as err:
            raise ValueError(f"file {str(path)!r}: bad PLY header line {line!r}.") from err
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"file {str(path)!r}: unknown PLY format {fmt!r}.")
    return fmt, elements, body


def _read_ascii_element(path, tokens, pos, n, props):
    """Read ``n`` rows of an ASCII element; returns ({name: values}, new position)."""
    out: dict[str, object] = {}
    if all(p[0] == "scalar" for p in props):
        k = len(props)
        block = tokens[pos:pos + n * k]
        if len(block) != n * k:
            raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
        arr = np.asarray(block, dtype=np.float64).reshape(n, k) if n else np.zeros((0, k))
        for j, p in enumerate(props):
            out[p[1]] = arr[:, j].astype(p[2])
        return out, pos + n * k
    # Fast path: every list has the same length as in the first row.
    if n and sum(p[0] == "list" for p in props) == 1:
        li = next(j for j, p in enumerate(props) if p[0] == "list")
        c = int(float(tokens[pos + li]))
        L = len(props) + c
        block = tokens[pos:pos + n * L]
        if len(block) == n * L:
            arr = np.asarray(block, dtype=np.float64).reshape(n, L)
            if np.all(arr[:, li] == c):
                col = 0
                for p in props:
                    if p[0] == "list":
                        out[p[1]] = (np.full(n, c), arr[:, col + 1:col + 1 + c].reshape(-1))
                        col += 1 + c
                    else:
                        out[p[1]] = arr[:, col].astype(p[2])
                        col += 1
                return out, pos + n * L
    cols: dict[str, list] = {p[1]: [] for p in props}
    counts: dict[str, list] = {p[1]: [] for p in props if p[0] == "list"}
    for _ in range(n):
        for p in props:
            if pos >= len(tokens):
                raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
            if p[0] == "list":
                c = int(float(tokens[pos]))
                cols[p[1]].extend(tokens[pos + 1:pos + 1 + c])
                counts[p[1]].append(c)
                pos += 1 + c
            else:
                cols[p[1]].append(tokens[pos])
                pos += 1
    for p in props:
        vals = np.asarray(cols[p[1]], dtype=np.float64)
        out[p[1]] = (np.asarray(counts[p[1]], dtype=np.int64), vals) if p[0] == "list" else vals.astype(p[2])
    return out, pos


def _read_binary_element(path, data, pos, n, props, endian):
    out: dict[str, object] = {}
    if all(p[0] == "scalar" for p in props):
        dt = np.dtype([(f"p{j}", endian + p[2]) for j, p in enumerate(props)])
        if pos + n * dt.itemsize > len(data):
            raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
        arr = np.frombuffer(data, dtype=dt, count=n, offset=pos)
        for j, p in enumerate(props):
            out[p[1]] = arr[f"p{j}"]
        return out, pos + n * dt.itemsize
    # Fast path: every list has the length of the first row's list.
    if n and sum(p[0] == "list" for p in props) == 1:
        fields, off, c = [], 0, None
        for j, p in enumerate(props):
            if p[0] == "list":
                cdt = np.dtype(endian + p[2])
                if pos + off + cdt.itemsize > len(data):
                    raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
                c = int(np.frombuffer(data, dtype=cdt, count=1, offset=pos + off)[0])
                fields += [(f"n{j}", cdt), (f"p{j}", endian + p[3], (c,))]
            else:
                fields.append((f"p{j}", endian + p[2]))
                off += np.dtype(p[2]).itemsize
        dt = np.dtype(fields)
        if pos + n * dt.itemsize <= len(data):
            arr = np.frombuffer(data, dtype=dt, count=n, offset=pos)
            li = next(j for j, p in enumerate(props) if p[0] == "list")
            if np.all(arr[f"n{li}"] == c):
                for j, p in enumerate(props):
                    out[p[1]] = (np.full(n, c), arr[f"p{j}"].reshape(-1)) if p[0] == "list" else arr[f"p{j}"]
                return out, pos + n * dt.itemsize
    cols: dict[str, list] = {p[1]: [] for p in props}
    counts: dict[str, list] = {p[1]: [] for p in props if p[0] == "list"}
    for _ in range(n):
        for p in props:
            if p[0] == "list":
                cdt, idt = np.dtype(endian + p[2]), np.dtype(endian + p[3])
                if pos + cdt.itemsize > len(data):
                    raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
                c = int(np.frombuffer(data, dtype=cdt, count=1, offset=pos)[0])
                pos += cdt.itemsize
                if pos + c * idt.itemsize > len(data):
                    raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
                cols[p[1]].append(np.frombuffer(data, dtype=idt, count=c, offset=pos))
                counts[p[1]].append(c)
                pos += c * idt.itemsize
            else:
                dt = np.dtype(endian + p[2])
                if pos + dt.itemsize > len(data):
                    raise ValueError(f"file {str(path)!r}: the PLY data ends early.")
                cols[p[1]].append(np.frombuffer(data, dtype=dt, count=1, offset=pos))
                pos += dt.itemsize
    for p in props:
        vals = np.concatenate(cols[p[1]]) if cols[p[1]] else np.zeros(0)
        out[p[1]] = (np.asarray(counts[p[1]], dtype=np.int64), vals) if p[0] == "list" else vals
    return out, pos


def read_ply(path: str | os.PathLike) -> Mesh:
    """Read a PLY file (ASCII or binary): the vertex positions and the faces (polygons become triangle fans)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"file {str(path)!r} cannot be read ({err.strerror or err}).") from err
    fmt, elements, pos = _parse_ply_header(path, data)
    tokens = data[pos:].split() if fmt == "ascii" else None
    tpos = 0
    endian = "<" if fmt == "binary_little_endian" else ">"
    found: dict[str, dict] = {}
    for name, n, props in elements:
        if fmt == "ascii":
            vals, tpos = _read_ascii_element(path, tokens, tpos, n, props)
        else:
            vals, pos = _read_binary_element(path, data, pos, n, props, endian)
        found.setdefault(name, vals)
    vert = found.get("vertex")
    if vert is None or not all(k in vert and not isinstance(vert[k], tuple) for k in "xyz"):
        raise ValueError(f"file {str(path)!r}: the PLY file has no vertex element with x, y, z.")
    dtype = np.result_type(*(np.asarray(vert[k]).dtype for k in "xyz"))
    dtype = dtype if dtype in (np.float32, np.float64) else np.float64
    v = np.stack([np.asarray(vert[k], dtype=dtype) for k in "xyz"], -1)
    t = np.zeros((0, 3), np.int64)
    face = found.get("face")
    if face is not None:
        key = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
        if key is None or not isinstance(face[key], tuple):
            raise ValueError(f"file {str(path)!r}: the PLY face element has no vertex_indices list.")
        counts, flat = face[key]
        flat = np.asarray(flat)
        if flat.size and not np.all(flat == np.round(flat)):
            raise ValueError(f"file {str(path)!r}: the PLY face indices are not integers.")
        counts = np.asarray(counts, dtype=np.int64)
        flat = flat.astype(np.int64)
        if counts.size and counts.min() < 3:
            raise ValueError(f"file {str(path)!r}: a PLY face has fewer than three vertices.")
        if counts.size and np.all(counts == 3):
            t = flat.reshape(-1, 3)
        else:
            t = _fan_array(counts, flat)
    if t.size and (t.min() < 0 or t.max() >= v.shape[0]):
        raise ValueError(f"file {str(path)!r}: a face refers to a vertex that the file does not define.")
    return _checked(path, v, t)


def write_ply(path: str | os.PathLike, mesh: Mesh, *, binary: bool = True) -> None:
    """Write ``mesh`` as PLY: binary little-endian by default, ASCII with ``binary=False``."""
    v = np.asarray(mesh.vertices)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    ftype, fcode = ("float", "<f4") if v.dtype == np.float32 else ("double", "<f8")
    if t.size and t.max() >= 2**31:
        raise ValueError("argument `mesh` has too many vertices for PLY's int vertex indices.")
    header = (
        "ply\n"
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0\n"
        "comment written by camfit\n"
        f"element vertex {v.shape[0]}\n"
        f"property {ftype} x\nproperty {ftype} y\nproperty {ftype} z\n"
        f"element face {t.shape[0]}\n"
        "property list uchar int vertex_indices\n"
        "end_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        if binary:
            fh.write(np.ascontiguousarray(v, dtype=fcode).tobytes())
            rows = np.zeros(t.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
            rows["n"] = 3
            rows["i"] = t
            fh.write(rows.tobytes())
        else:
            fmt = _fmt(v.dtype)
            if v.size:
                np.savetxt(fh, v, fmt=f"{fmt} {fmt} {fmt}")
            if t.size:
                np.savetxt(fh, t, fmt="3 %d %d %d")


# ------------------------------------------------------------------------------------------- dispatch


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read an ``.obj`` or ``.ply`` file (chosen by the file name's suffix)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".obj":
        return read_obj(path)
    if suffix == ".ply":
        return read_ply(path)
    raise ValueError(f"file {str(path)!r} must end in .obj or .ply, got suffix {suffix!r}.")


def write_mesh(path: str | os.PathLike, mesh: Mesh, *, binary: bool = True) -> None:
    """Write an ``.obj`` or ``.ply`` file (chosen by the suffix; ``binary`` applies to PLY)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".obj":
        write_obj(path, mesh)
    elif suffix == ".ply":
        write_ply(path, mesh, binary=binary)
    else:
        raise ValueError(f"argument `path` must end in .obj or .ply, got {str(path)!r}.")
