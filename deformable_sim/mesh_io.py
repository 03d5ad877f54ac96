"""Mesh file readers that keep the file's own vertex numbering.

:func:`deformable_sim.mesh.load_mesh` reads files here rather than through
trimesh for OBJ, PLY and OFF, for two reasons:

- Error messages must quote vertex numbers as the file counts them (1-based
  in OBJ ``f`` lines, 0-based in PLY and OFF). trimesh's OBJ loader
  renumbers vertices (it splits them at UV seams and drops unused ones),
  so its indices cannot be traced back to the file.
- trimesh 4-5 drops a PLY ``tristrips`` element silently, so a strip-encoded
  scan loads with vertices and no faces.

Polygons are fan-triangulated and triangle strips (with ``-1`` restarts) are
decoded with alternating winding; the counts are kept so that the loader can
report them. STL goes through trimesh (an STL has no shared vertices: its
"vertex numbers" are facet corners, 0-based, corner n belonging to facet
n // 3).
"""
from __future__ import annotations

from dataclasses import dataclass
import os
import re

import numpy as np

__all__ = ['RawMesh', 'MeshReadError', 'read_mesh_file', 'strips_to_triangles',
           'fan_triangulate']


class MeshReadError(ValueError):
    """The file is not a readable mesh of its format; the message says where and why."""


@dataclass
class RawMesh:
    """A mesh as stored in a file, before any welding or validation.

    Attributes:
        vertices: coordinates in file units, shape (vertex_count, 3), float64, in
            file order (index i is the file's vertex i, counted from 0).
        faces: triangles as 0-based indices into ``vertices``, shape (face_count, 3),
            int64 (polygons and strips already triangulated).
        numbering_base: what the file calls vertex 0: 1 for OBJ, 0 for PLY/OFF/STL.
        numbering: how the file counts vertices, for messages.
        polygons_triangulated: faces with more than three corners that were
            fan-triangulated.
        strips: triangle strips decoded (PLY ``tristrips``).
        strip_triangles: triangles those strips gave (degenerate strip joins skipped).
        out_of_range: faces that name a vertex the file does not have (dropped), at
            most 5 examples, each (what, number, corner as written), e.g.
            ('line', 12, 40) for an OBJ f line or ('face', 3, 99) for a PLY/OFF face.
        out_of_range_count: how many faces were dropped for that.
    """

    vertices: np.ndarray
    faces: np.ndarray
    numbering_base: int
    numbering: str
    polygons_triangulated: int = 0
    strips: int = 0
    strip_triangles: int = 0
    out_of_range: tuple = ()
    out_of_range_count: int = 0


def fan_triangulate(polygons) -> tuple[np.ndarray, int]:
    """Triangulate polygons as fans from their first corner.

    Args:
        polygons: a (F, k) integer array (all faces k corners) or a sequence of
            vertex index sequences, one per face.

    Returns:
        (triangles shape (T, 3) int64, number of faces with more than 3 corners).
        Faces with fewer than 3 corners are skipped.
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        groups = {polygons.shape[1]: polygons}
    else:
        by_len: dict[int, list] = {}
        for p in polygons:
            by_len.setdefault(len(p), []).append(p)
        groups = {k: np.asarray(g, dtype=np.int64).reshape(len(g), k) for k, g in by_len.items()}
    tris = []
    bigger = 0
    for k, arr in sorted(groups.items()):
        if k < 3:
            continue
        arr = arr.astype(np.int64, copy=False)
        if k > 3:
            bigger += arr.shape[0]
        for i in range(1, k - 1):
            tris.append(arr[:, [0, i, i + 1]])
    if not tris:
        return np.zeros((0, 3), dtype=np.int64), bigger
    return np.ascontiguousarray(np.concatenate(tris)), bigger


def strips_to_triangles(strip_lists: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """Decode triangle strips into triangles.

    Each list is one or more strips separated by ``-1`` (the PLY ``tristrips``
    convention). In a strip (v0, v1, v2, v3, ...) triangle k is
    (v_k, v_k+1, v_k+2) for even k and (v_k+1, v_k, v_k+2) for odd k, so all
    triangles share the first one's winding. Triangles with a repeated vertex are
    the strip's deliberate joins and are skipped.

    Args:
        strip_lists: integer arrays, shape (L,) each.

    Returns:
        (triangles shape (T, 3) int64, number of strips).
    """
    if not strip_lists:
        return np.zeros((0, 3), dtype=np.int64), 0
    s = np.concatenate([np.append(np.asarray(x, dtype=np.int64), -1) for x in strip_lists])
    restart = s < 0
    # Position of each entry within its strip.
    strip_id = np.cumsum(restart) - restart
    starts = np.flatnonzero(np.concatenate([[True], restart[:-1]]))
    local = np.arange(s.shape[0]) - starts[strip_id]
    strips = int(np.sum(np.bincount(strip_id[~restart]) > 0)) if (~restart).any() else 0
    k = np.arange(s.shape[0] - 2)
    ok = ~(restart[k] | restart[k + 1] | restart[k + 2])
    k = k[ok]
    a, b, c = s[k], s[k + 1], s[k + 2]
    odd = (local[k] % 2) == 1
    tri = np.stack([np.where(odd, b, a), np.where(odd, a, b), c], axis=1)
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 2] != tri[:, 0])
    return tri[keep], strips


def _valid_polygons(polygons, vertex_count: int):
    """Split faces into those whose corners all exist and up to five examples of the rest.

    Args:
        polygons: a (F, k) integer array (every face k corners) or a list of index arrays.
        vertex_count: vertices in the file.

    Returns:
        (valid faces, same kind as given; examples as ('face', file face number, first bad
        corner); number of invalid faces).
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        p = polygons.astype(np.int64)
        bad = ((p < 0) | (p >= vertex_count)).any(axis=1)
        rows = np.flatnonzero(bad)
        examples = [('face', int(i), int(p[i][(p[i] < 0) | (p[i] >= vertex_count)][0]))
                    for i in rows[:5]]
        return p[~bad], examples, int(rows.shape[0])
    good, examples, bad = [], [], 0
    for i, poly in enumerate(polygons):
        poly = np.asarray(poly, dtype=np.int64)
        if poly.size and (poly.min() < 0 or poly.max() >= vertex_count):
            bad += 1
            if len(examples) < 5:
                examples.append(('face', i, int(poly[(poly < 0) | (poly >= vertex_count)][0])))
        else:
            good.append(poly)
    return good, examples, bad


# --- OBJ ------------------------------------------------------------------------------------

_OBJ_SLASH = re.compile(r'/\S*')


def _read_obj(path: str) -> RawMesh:
    with open(path, 'rb') as fh:
        text = fh.read().decode('utf-8', errors='replace')
    text = text.replace('\\\r\n', ' ').replace('\\\n', ' ')     # line continuations
    text = text.replace('\r\n', '\n').replace('\r', '\n')
    fast = _read_obj_fast(text)
    return fast if fast is not None else _read_obj_lines(text)


def _read_obj_fast(text: str) -> RawMesh | None:
    """Vectorised reading of the common case, or None for anything unusual.

    Anything unusual (a malformed number, negative or out-of-range indices, faces
    with fewer than three corners) goes to the line-by-line reader, which says
    on which line the problem is.
    """
    lines = [ln.lstrip() for ln in text.split('\n')]
    try:
        v = np.array([ln.split(None, 4)[1:4] for ln in lines if ln[:2] in ('v ', 'v\t')],
                     dtype=np.float64).reshape(-1, 3)
    except ValueError:     # a vertex with fewer than three numbers, or not a number
        return None
    rows = _OBJ_SLASH.sub('', '\n'.join(ln[2:] for ln in lines
                                         if ln[:2] in ('f ', 'f\t'))).split('\n')
    if '-' in ''.join(rows):
        return None
    split = [r.split() for r in rows if r.strip()]
    lengths = np.fromiter((len(r) for r in split), dtype=np.int64, count=len(split))
    if lengths.size and lengths.min() < 3:
        return None
    try:
        if lengths.size and np.all(lengths == 3):
            polys = np.array(split, dtype=np.int64).reshape(-1, 3) - 1
            bad = polys.size and (polys.min() < 0 or polys.max() >= v.shape[0])
        else:
            polys = [[int(t) - 1 for t in r] for r in split]
            bad = any(min(p) < 0 or max(p) >= v.shape[0] for p in polys)
    except ValueError:
        return None
    if bad:
        return None
    faces, triangulated = fan_triangulate(polys if len(split) else [])
    return RawMesh(v, faces, 1, _OBJ_NUMBERING, polygons_triangulated=triangulated)


_OBJ_NUMBERING = 'OBJ vertex numbers (1-based, as the f lines count them)'


def _read_obj_lines(text: str) -> RawMesh:
    vertices: list[list[float]] = []
    polygons: list[list[int]] = []
    bad_refs: list[tuple[int, int]] = []
    bad_count = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line or line[0] not in 'vf':
            continue
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == 'v':
            try:
                vertices.append([float(parts[1]), float(parts[2]), float(parts[3])])
            except (IndexError, ValueError):
                raise MeshReadError(f'line {lineno}: a vertex needs three numbers, got '
                                    f'{line.strip()[:60]!r}') from None
        elif key == 'f':
            try:
                idx = [int(tok.split('/', 1)[0]) for tok in parts[1:]]
            except ValueError:
                raise MeshReadError(f'line {lineno}: face corners must be vertex numbers, got '
                                    f'{line.strip()[:60]!r}') from None
            n = len(vertices)
            # Negative numbers count back from the last vertex read so far; 0 is invalid.
            resolved = [i - 1 if i > 0 else (n + i if i < 0 else -10 ** 12) for i in idx]
            if any(r < 0 or r >= n for r in resolved):
                bad_count += 1
                if len(bad_refs) < 5:
                    bad_refs.append((lineno, next(i for i, r in zip(idx, resolved)
                                                  if r < 0 or r >= n)))
                continue
            polygons.append(resolved)
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces, triangulated = fan_triangulate(polygons)
    return RawMesh(v, faces, 1, _OBJ_NUMBERING,
                   polygons_triangulated=triangulated,
                   out_of_range=tuple(('line', ln, ref) for ln, ref in bad_refs),
                   out_of_range_count=bad_count)


# --- PLY ------------------------------------------------------------------------------------

_PLY_TYPES = {'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1', 'short': 'i2',
              'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2', 'int': 'i4', 'int32': 'i4',
              'uint': 'u4', 'uint32': 'u4', 'float': 'f4', 'float32': 'f4', 'double': 'f8',
              'float64': 'f8'}


def _ply_header(data: bytes):
    end = data.find(b'end_header')
    if not data.startswith(b'ply') or end < 0:
        raise MeshReadError('not a PLY file (no "ply" magic or no "end_header")')
    body_start = data.index(b'\n', end) + 1
    fmt = None
    elements = []
    for raw in data[:end].decode('ascii', errors='replace').splitlines()[1:]:
        tok = raw.split()
        if not tok or tok[0] in ('comment', 'obj_info'):
            continue
        if tok[0] == 'format':
            fmt = tok[1]
        elif tok[0] == 'element':
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == 'property':
            if not elements:
                raise MeshReadError(f'property before any element: {raw!r}')
            try:
                if tok[1] == 'list':
                    elements[-1][2].append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
                else:
                    elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]], None))
            except (KeyError, IndexError):
                raise MeshReadError(f'unknown property type in {raw!r}') from None
    if fmt not in ('ascii', 'binary_little_endian', 'binary_big_endian'):
        raise MeshReadError(f'unknown PLY format {fmt!r}')
    return fmt, elements, body_start


def _ply_binary(data: bytes, pos: int, elements, endian: str):
    out = {}
    for name, count, props in elements:
        lists = [p for p in props if p[2] is not None]
        if not lists:
            dt = np.dtype([(p[0], endian + p[1]) for p in props])
            arr = np.frombuffer(data, dt, count, offset=pos)
            pos += count * dt.itemsize
            out[name] = {p[0]: arr[p[0]] for p in props}
            continue
        if count == 0:
            out[name] = {p[0]: [] for p in props}
            continue
        # Fast path: every list of this element has the length of the first one.
        fields, off = [], pos
        for p in props:
            if p[2] is None:
                fields.append((p[0], endian + p[1]))
                off += np.dtype(p[1]).itemsize
            else:
                length = int(np.frombuffer(data, endian + p[1], 1, offset=off)[0])
                fields.append((p[0] + '#n', endian + p[1]))
                fields.append((p[0], endian + p[2], (length,)))
                off += np.dtype(p[1]).itemsize + length * np.dtype(p[2]).itemsize
        dt = np.dtype(fields)
        if pos + count * dt.itemsize <= len(data):
            arr = np.frombuffer(data, dt, count, offset=pos)
            fixed = all(np.all(arr[p[0] + '#n'] == arr[p[0]].shape[1]) for p in lists)
            if fixed:
                pos += count * dt.itemsize
                out[name] = {p[0]: arr[p[0]] for p in props}
                continue
        cols = {p[0]: [] for p in props}
        for _ in range(count):
            for p in props:
                if p[2] is None:
                    cols[p[0]].append(np.frombuffer(data, endian + p[1], 1, offset=pos)[0])
                    pos += np.dtype(p[1]).itemsize
                else:
                    n = int(np.frombuffer(data, endian + p[1], 1, offset=pos)[0])
                    pos += np.dtype(p[1]).itemsize
                    cols[p[0]].append(np.frombuffer(data, endian + p[2], n, offset=pos))
                    pos += n * np.dtype(p[2]).itemsize
        out[name] = cols
    return out


def _ply_ascii(data: bytes, pos: int, elements):
    lines = data[pos:].decode('ascii', errors='replace').split('\n')
    out = {}
    li = 0
    for name, count, props in elements:
        cols = {p[0]: [] for p in props}
        scalar_only = all(p[2] is None for p in props)
        block = []
        for _ in range(count):
            while li < len(lines) and not lines[li].strip():
                li += 1
            if li >= len(lines):
                raise MeshReadError(f'file ends inside element "{name}"')
            block.append(lines[li])
            li += 1
        if scalar_only:
            table = np.array(' '.join(block).split(), dtype=np.float64)
            table = table.reshape(count, -1)[:, :len(props)] if count else \
                np.zeros((0, len(props)))
            out[name] = {p[0]: table[:, k] for k, p in enumerate(props)}
            continue
        for row in block:
            tok = row.split()
            k = 0
            for p in props:
                if p[2] is None:
                    cols[p[0]].append(float(tok[k]))
                    k += 1
                else:
                    n = int(tok[k])
                    cols[p[0]].append(np.array(tok[k + 1:k + 1 + n], dtype=np.int64))
                    k += 1 + n
        out[name] = cols
    return out


def _read_ply(path: str) -> RawMesh:
    with open(path, 'rb') as fh:
        data = fh.read()
    fmt, elements, pos = _ply_header(data)
    try:
        if fmt == 'ascii':
            table = _ply_ascii(data, pos, elements)
        else:
            table = _ply_binary(data, pos, elements, '<' if fmt == 'binary_little_endian' else '>')
    except (ValueError, IndexError) as exc:
        if isinstance(exc, MeshReadError):
            raise
        raise MeshReadError(f'the {fmt} body does not match its header ({exc})') from None
    vert = table.get('vertex')
    if vert is None or not all(k in vert for k in 'xyz'):
        raise MeshReadError('no "vertex" element with x, y, z properties')
    v = np.stack([np.asarray(vert[k], dtype=np.float64) for k in 'xyz'], axis=1).reshape(-1, 3)
    face = table.get('face', {})
    key = next((k for k in ('vertex_indices', 'vertex_index') if k in face), None)
    raw_faces = face.get(key, []) if key else []
    strips_el = table.get('tristrips', {})
    strip_lists = [np.asarray(p, dtype=np.int64) for p in strips_el.get('vertex_indices', [])]
    n = v.shape[0]
    good_polys, examples, bad = _valid_polygons(raw_faces, n)
    faces, triangulated = fan_triangulate(good_polys)
    strip_tris, strips = strips_to_triangles(strip_lists)
    if strip_tris.size:
        out = (strip_tris >= n).any(axis=1)
        if out.any():
            bad += int(out.sum())
            examples += [('strip triangle', int(i), int(strip_tris[i].max()))
                         for i in np.flatnonzero(out)[:max(0, 5 - len(examples))]]
            strip_tris = strip_tris[~out]
        faces = np.concatenate([faces, strip_tris])
    return RawMesh(v, faces, 0, 'PLY vertex numbers (0-based, as PLY counts them)',
                   polygons_triangulated=triangulated, strips=strips,
                   strip_triangles=int(strip_tris.shape[0]), out_of_range=tuple(examples),
                   out_of_range_count=bad)


# --- OFF ------------------------------------------------------------------------------------

def _read_off(path: str) -> RawMesh:
    with open(path, 'rb') as fh:
        text = fh.read().decode('ascii', errors='replace')
    lines = [ln.split('#', 1)[0].split() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines or not lines[0][0].endswith('OFF'):
        raise MeshReadError('not an OFF file (no "OFF" header)')
    head = lines[0]
    if head[0] not in ('OFF', 'COFF', 'NOFF', 'CNOFF', 'STOFF', 'STCOFF', 'STNOFF'):
        raise MeshReadError(f'OFF variant {head[0]!r} is not supported (3D ASCII OFF only)')
    rest = lines[1:]
    counts = head[1:] if len(head) > 1 else (rest.pop(0) if rest else [])
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise MeshReadError('the OFF header needs vertex and face counts') from None
    if len(rest) < nv + nf:
        raise MeshReadError(f'the header promises {nv} vertices and {nf} faces, the file has '
                            f'{len(rest)} data lines')
    try:
        v = np.array([[float(x) for x in ln[:3]] for ln in rest[:nv]], dtype=np.float64)
        polygons = []
        for ln in rest[nv:nv + nf]:
            k = int(ln[0])
            polygons.append(np.array([int(x) for x in ln[1:1 + k]], dtype=np.int64))
    except ValueError as exc:
        raise MeshReadError(f'bad number in the OFF body ({exc})') from None
    v = v.reshape(-1, 3)
    good, examples, bad = _valid_polygons(polygons, nv)
    faces, triangulated = fan_triangulate(good)
    return RawMesh(v, faces, 0, 'OFF vertex numbers (0-based, as OFF counts them)',
                   polygons_triangulated=triangulated, out_of_range=tuple(examples),
                   out_of_range_count=bad)


# --- STL ------------------------------------------------------------------------------------

def _read_stl(path: str) -> RawMesh:
    import trimesh
    try:
        loaded = trimesh.load_mesh(path, file_type='stl', process=False)
    except Exception as exc:  # trimesh raises many types on malformed files
        raise MeshReadError(str(exc)) from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(geoms) if geoms else trimesh.Trimesh()
    return RawMesh(np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3),
                   np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3), 0,
                   'STL facet corners (0-based; corner n is a corner of facet n // 3)')


_READERS = {'obj': _read_obj, 'ply': _read_ply, 'off': _read_off, 'stl': _read_stl}


def read_mesh_file(path: str | os.PathLike, ext: str) -> RawMesh:
    """Read an OBJ, PLY (ASCII or binary, faces and triangle strips), OFF or STL file.

    Texture coordinates, normals, colours and materials are ignored.

    Args:
        path: the file.
        ext: format, one of 'obj', 'ply', 'off', 'stl'.

    Returns:
        The file's vertices (file units, file order) and triangles.

    Raises:
        MeshReadError: the file does not parse as that format.
    """
    return _READERS[ext](os.fspath(path))
