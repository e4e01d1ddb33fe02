"""Point-cloud files: a `.ply` (read with trimesh) or a `.pcd` (PCL's format: ascii, binary and
binary_compressed data, read here), as Open3D and ROS write them, to points and per-point instance labels.

    pts = cloud_file.read("scan.ply")   # PointFile: xyz [P, 3] float64, labels [P] int64 or None
    pts.label_field                     # the property the labels came from ("label", "instance", ...)

Labels come from the first vertex property named one of `LABEL_FIELDS` (an instance id per point; negative:
background). Points with a NaN or infinite coordinate (an organised cloud's pixels without a return) are dropped.
Every problem is a `CloudFileError` (a ValueError) naming the file and what is wrong.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

LABEL_FIELDS = ("label", "labels", "instance", "instance_id", "instance_label", "segment", "segment_id",
                "object", "object_id", "obj")
SUFFIXES = (".ply", ".pcd")


class CloudFileError(ValueError):
    """A point-cloud file that cannot be used."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path


@dataclass(frozen=True)
class PointFile:
    """The points of a cloud file: xyz [P, 3] float64 (the file's frame and units), labels [P] int64 or None, and
    the property the labels came from."""

    xyz: np.ndarray
    labels: np.ndarray | None
    label_field: str | None = None

    @property
    def num_points(self) -> int:
        return int(len(self.xyz))


def read(path: str) -> PointFile:
    """The points and labels of a `.ply` or `.pcd` file (module docstring)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no point-cloud file at {path}")
    if os.path.isdir(path):
        raise CloudFileError(path, "is a folder, not a point-cloud file")
    ext = os.path.splitext(path)[1].lower()
    with open(path, "rb") as f:
        head = f.read(64)
    if not head:
        raise CloudFileError(path, "is empty (0 bytes)")
    if head.startswith(b"ply"):
        columns = _read_ply(path)
    elif head.lstrip().startswith((b"#", b"VERSION", b"FIELDS")) and ext != ".ply":
        columns = _read_pcd(path)
    elif head.startswith(b"PK\x03\x04"):
        raise CloudFileError(path, "is an .npz archive, not a point cloud: plan it with --observation")
    else:
        raise CloudFileError(path, f"is neither a PLY (it would begin 'ply') nor a PCD point cloud{_suffix(ext)}")
    return _points(path, columns)


def _suffix(ext: str) -> str:
    return "" if ext in SUFFIXES else f" (its suffix {ext or '(none)'}: gp3 reads {', '.join(SUFFIXES)})"


def _points(path: str, columns: dict[str, np.ndarray]) -> PointFile:
    names = {k.lower(): k for k in columns}
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise CloudFileError(path, f"has no {'/'.join(missing)} coordinate property (it has {list(columns)})")
    try:
        xyz = np.stack([np.asarray(columns[names[c]], np.float64).reshape(-1) for c in "xyz"], axis=-1)
    except (TypeError, ValueError) as e:
        raise CloudFileError(path, f"its x, y, z properties are not numbers ({e})") from None
    field = next((names[f] for f in LABEL_FIELDS if f in names), None)
    labels = None
    if field is not None:
        raw = np.asarray(columns[field]).reshape(-1)
        if raw.shape[0] != xyz.shape[0]:
            raise CloudFileError(path, f"property {field!r} has {raw.shape[0]} values for {xyz.shape[0]} points")
        if np.issubdtype(raw.dtype, np.floating):
            if not np.all(np.isfinite(raw[np.isfinite(xyz).all(-1)])) or np.any(raw != np.round(raw)):
                raise CloudFileError(path, f"property {field!r} must hold whole instance ids, got values such as "
                                     f"{raw[raw != np.round(raw)][:1].tolist() or 'NaN'}")
        elif not np.issubdtype(raw.dtype, np.integer):
            raise CloudFileError(path, f"property {field!r} must hold instance ids, got dtype {raw.dtype}")
        labels = np.nan_to_num(raw.astype(np.float64), nan=-1).astype(np.int64)
    keep = np.isfinite(xyz).all(axis=-1)
    if not keep.any():
        raise CloudFileError(path, "holds no point with finite coordinates" if len(xyz) else "holds no points")
    return PointFile(xyz=xyz[keep], labels=None if labels is None else labels[keep], label_field=field)


# ---------------------------------------------------------------------------------------------------------------
# PLY


def _read_ply(path: str) -> dict[str, np.ndarray]:
    import trimesh  # optional until a PLY file is read: trimesh takes a second to import

    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except Exception as e:  # trimesh raises many kinds on a broken file  # noqa: BLE001
        raise CloudFileError(path, f"is not a readable PLY file ({type(e).__name__}: "
                             f"{' '.join(str(e).split()) or 'no detail'})") from None
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    if isinstance(raw, dict) and raw:  # ascii: one array per property
        return {name: np.asarray(v).reshape(len(np.asarray(v)), -1)[:, 0] for name, v in raw.items()}
    if raw is not None and getattr(raw, "dtype", None) is not None and raw.dtype.names:  # binary: a record array
        return {name: np.asarray(raw[name]) for name in raw.dtype.names}
    verts = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))))
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise CloudFileError(path, "holds no vertices")
    return {"x": verts[:, 0], "y": verts[:, 1], "z": verts[:, 2]}


# ---------------------------------------------------------------------------------------------------------------
# PCD


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _pcd_header(path: str, raw: bytes) -> tuple[dict[str, list[str]], int]:
    """The header's entries (upper-case key -> values) and the offset of the data."""
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise CloudFileError(path, "has a PCD header without a DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            return header, pos


def _read_pcd(path: str) -> dict[str, np.ndarray]:
    raw = open(path, "rb").read()
    header, start = _pcd_header(path, raw)
    fields = header.get("FIELDS", [])
    if not fields:
        raise CloudFileError(path, "has a PCD header without FIELDS")
    n = len(fields)
    sizes = header.get("SIZE", ["4"] * n)
    types = header.get("TYPE", ["F"] * n)
    counts = header.get("COUNT", ["1"] * n)
    if not (len(sizes) == len(types) == len(counts) == n):
        raise CloudFileError(path, f"has a PCD header whose FIELDS, SIZE, TYPE and COUNT differ in length "
                             f"({n}, {len(sizes)}, {len(types)}, {len(counts)})")
    try:
        sizes, counts = [int(s) for s in sizes], [int(c) for c in counts]
        width = int(header.get("WIDTH", ["0"])[0])
        height = int(header.get("HEIGHT", ["1"])[0])
        points = int(header.get("POINTS", [str(width * height)])[0])
    except ValueError:
        raise CloudFileError(path, "has a PCD header with a SIZE, COUNT, WIDTH, HEIGHT or POINTS that is not a "
                             "whole number") from None
    dtypes = []
    for f, s, t, c in zip(fields, sizes, types, counts):
        code = _PCD_TYPES.get((t.upper(), s))
        if code is None:
            raise CloudFileError(path, f"field {f!r} has TYPE {t} and SIZE {s}, which PCD does not define")
        dtypes.append((f, "<" + code, (c,)) if c > 1 else (f, "<" + code))
    dt = np.dtype(dtypes)
    kind = header["DATA"][0].lower() if header["DATA"] else ""
    body = raw[start:]
    if kind == "ascii":
        try:
            table = np.loadtxt(body.decode("ascii").splitlines(), dtype=np.float64, ndmin=2)
        except ValueError as e:
            raise CloudFileError(path, f"has ascii PCD data that are not numbers ({e})") from None
        if table.shape[0] != points or table.shape[1] != sum(counts):
            raise CloudFileError(path, f"has {table.shape[0]} rows of {table.shape[1]} values for the {points} "
                                 f"points of {sum(counts)} values its header declares")
        out, col = {}, 0
        for f, c in zip(fields, counts):
            out[f] = table[:, col] if c == 1 else table[:, col:col + c]
            col += c
        return out
    if kind == "binary":
        if len(body) < points * dt.itemsize:
            raise CloudFileError(path, f"is cut short: {len(body)} bytes of binary data for {points} points of "
                                 f"{dt.itemsize} bytes")
        data = np.frombuffer(body[: points * dt.itemsize], dtype=dt)
        return {f: data[f] for f in fields}
    if kind == "binary_compressed":
        if len(body) < 8:
            raise CloudFileError(path, "is cut short: no compressed data")
        packed, unpacked = (int(x) for x in np.frombuffer(body[:8], "<u4"))
        data = lzf_decompress(body[8:8 + packed], unpacked, path)
        out, at = {}, 0
        for name in fields:  # field by field, each for every point
            sub = dt.fields[name][0]
            size = sub.itemsize * points
            out[name] = np.frombuffer(data[at:at + size], dtype=sub).copy()
            at += size
        return out
    raise CloudFileError(path, f"has PCD DATA {kind!r}: expected ascii, binary or binary_compressed")


def lzf_decompress(data: bytes, size: int, path: str = "") -> bytes:
    """LibLZF's decompression (PCD's binary_compressed data) of `data` to `size` bytes."""
    out = bytearray(size)
    i = o = 0
    n = len(data)
    try:
        while i < n:
            ctrl = data[i]
            i += 1
            if ctrl < 32:  # a run of ctrl + 1 literal bytes
                run = ctrl + 1
                if i + run > n or o + run > size:
                    raise IndexError
                out[o:o + run] = data[i:i + run]
                i += run
                o += run
            else:  # a back reference of length (ctrl >> 5) + 2, or more
                length = ctrl >> 5
                if length == 7:
                    length += data[i]
                    i += 1
                back = o - ((ctrl & 0x1F) << 8) - data[i] - 1
                i += 1
                length += 2
                if back < 0 or o + length > size:
                    raise IndexError
                for _ in range(length):  # may overlap itself
                    out[o] = out[back]
                    o += 1
                    back += 1
    except IndexError:
        raise CloudFileError(path, "has damaged binary_compressed PCD data") from None
    if o != size:
        raise CloudFileError(path, f"has binary_compressed PCD data of {o} bytes where its header says {size}")
    return bytes(out)


# ---------------------------------------------------------------------------------------------------------------
# Writing (for tests and for users' own conversions)


def write_ply(path: str, xyz: np.ndarray, labels: np.ndarray | None = None, label_field: str = "label") -> str:
    """A binary little-endian PLY of points [P, 3] (float32) with an int32 label per point where given."""
    xyz = np.asarray(xyz, np.float32)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([(label_field, "<i4")] if labels is not None else [])
    data = np.zeros(len(xyz), np.dtype(fields))
    data["x"], data["y"], data["z"] = xyz.T
    if labels is not None:
        data[label_field] = np.asarray(labels, np.int32)
    props = "".join(f"property {'float' if t == '<f4' else 'int'} {n}\n" for n, t in fields)
    with open(path, "wb") as f:
        f.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n{props}end_header\n".encode())
        f.write(data.tobytes())
    return path


def write_pcd(path: str, xyz: np.ndarray, labels: np.ndarray | None = None, data: str = "binary") -> str:
    """A PCD v0.7 of points [P, 3] (float32) with a uint32 `label` where given; data "ascii" or "binary"."""
    xyz = np.asarray(xyz, np.float32)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("label", "<u4")] if labels is not None else [])
    table = np.zeros(len(xyz), np.dtype(fields))
    table["x"], table["y"], table["z"] = xyz.T
    if labels is not None:
        table["label"] = np.asarray(labels, np.uint32)
    k = len(fields)
    header = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {' '.join(n for n, _ in fields)}\n"
              f"SIZE {' '.join(['4'] * k)}\nTYPE {' '.join('F' if t == '<f4' else 'U' for _, t in fields)}\n"
              f"COUNT {' '.join(['1'] * k)}\nWIDTH {len(xyz)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {len(xyz)}\nDATA {data}\n")
    with open(path, "wb") as f:
        f.write(header.encode())
        if data == "binary":
            f.write(table.tobytes())
        else:
            for row in table:
                f.write((" ".join(repr(float(v)) if i < 3 else str(int(v)) for i, v in enumerate(row))
                         + "\n").encode())
    return path
