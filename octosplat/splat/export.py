"""PLY files: Gaussians in the standard 3DGS property layout, and coloured point clouds.

Writes binary little-endian PLY with numpy (no extra dependency) through atomic writes, and reads
it back for round trips. It knows nothing about backbones; they pass arrays.

Gaussian layout (the INRIA 3DGS order that SuperSplat, the SIBR viewer, GaussianSplats3D and
gsplat read; all float32, pre-activation values)::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 .. f_rest_44 opacity scale_0 scale_1 scale_2
    rot_0 rot_1 rot_2 rot_3 [extra properties]

* ``f_dc`` is the degree-0 spherical-harmonics coefficient: colour = 0.5 + C0 * f_dc with
  C0 = 0.28209479177387814; plain-RGB models (SplaTAM family) store (rgb - 0.5) / C0.
* ``f_rest`` is padded with 45 zeros (SH degree 3 layout), which the INRIA loader requires.
* ``opacity`` is a logit, ``scale_*`` are log standard deviations (isotropic models repeat their
  one scale three times; 2-scale surfels get a flat third axis), ``rot_*`` an unnormalised
  quaternion wxyz (identity when the model has no rotation). Normals are zeros.
* Extra per-Gaussian properties (e.g. ``semantic_0..2``) follow the standard ones; viewers look
  properties up by name and ignore them.

Point clouds: ``x y z`` float32, ``red green blue`` uchar, optional ``label`` int32 (Open3D,
CloudCompare and MeshLab read these names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.io.atomic import write_bytes

SH_C0 = 0.28209479177387814
NUM_F_REST = 45
FLAT_LOG_SCALE = math.log(1e-7)
"""Log scale written for the missing third axis of 2-scale surfels (a flat disc)."""

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_NUMPY_TO_PLY = {
    "i1": "char",
    "u1": "uchar",
    "i2": "short",
    "u2": "ushort",
    "i4": "int",
    "u4": "uint",
    "f4": "float",
    "f8": "double",
}


# ----------------------------------------------------------------------------- generic PLY


def write_ply(path: str | Path, vertices: np.ndarray, comments: tuple[str, ...] = ()) -> Path:
    """Atomically write a structured array ``vertices`` [N] as the ``vertex`` element of a binary
    little-endian PLY file; returns the path."""
    names = vertices.dtype.names or ()
    if not names:
        raise ValidationError("vertices", vertices.dtype, "a structured array with named fields")
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {len(vertices)}")
    le_fields = []
    for name in names:
        dt = vertices.dtype[name]
        code = dt.str.lstrip("<>|=")
        if code not in _NUMPY_TO_PLY or dt.shape:
            raise ValidationError(f"vertices.{name}", dt, "a scalar int/uint/float field")
        lines.append(f"property {_NUMPY_TO_PLY[code]} {name}")
        le_fields.append((name, "<" + code))
    lines.append("end_header")
    body = np.ascontiguousarray(vertices.astype(np.dtype(le_fields))).tobytes()
    return write_bytes(path, ("\n".join(lines) + "\n").encode("ascii") + body)


def read_ply(path: str | Path) -> np.ndarray:
    """The ``vertex`` element of a PLY file (binary either endianness, or ascii) as a structured
    array; elements before it must have scalar properties only.

    Raises:
        ValidationError: for a file that is not PLY, is truncated, or has no vertex element.
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValidationError("ply", str(path), "a PLY file with a header")
    body_start = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise ValidationError("ply.header", line, "a property after an element line")
            if parts[1] == "list":
                elements[-1][2].append((parts[-1], "list"))
            else:
                if parts[1] not in _PLY_TYPES:
                    raise ValidationError("ply.header", line, f"a type in {sorted(_PLY_TYPES)}")
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise ValidationError("ply.format", fmt, "binary_little_endian, binary_big_endian or ascii")
    offset = body_start
    for name, count, props in elements:
        if any(t == "list" for _, t in props):
            if name == "vertex":
                raise ValidationError("ply.vertex", "a list property", "scalar properties")
            raise ValidationError(f"ply.{name}", "a list property before the vertex element", "vertex first")
        if fmt == "ascii":
            dtype = np.dtype([(n, t) for n, t in props])
            text = data[offset:].decode("ascii").split()
            need = count * len(props)
            if len(text) < need:
                raise ValidationError("ply", f"{len(text)} values", f"{need} values for {count} {name}")
            table = np.array(text[:need], dtype=np.float64).reshape(count, len(props))
            out = np.empty(count, dtype=dtype)
            for j, (n, _) in enumerate(props):
                out[n] = table[:, j]
            if name == "vertex":
                return out
            raise ValidationError("ply", f"ascii element {name!r} before vertex", "vertex first")
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(n, order + t) for n, t in props])
        size = count * dtype.itemsize
        if offset + size > len(data):
            raise ValidationError(
                "ply", f"{len(data) - offset} bytes of {name}", f"{size} bytes (truncated file)"
            )
        if name == "vertex":
            return np.frombuffer(data, dtype=dtype, count=count, offset=offset).astype(
                dtype.newbyteorder("=")
            )
        offset += size
    raise ValidationError("ply", "no vertex element", "an 'element vertex' in the header")


# ----------------------------------------------------------------------------- Gaussians


@dataclass
class GaussianPly:
    """Gaussians as stored in a 3DGS .ply (pre-activation values).

    Attributes:
        means: [N, 3] float32 centres, metres.
        normals: [N, 3] float32 (zeros in files written here).
        f_dc: [N, 3] SH degree-0 coefficients.
        f_rest: [N, K] higher SH coefficients, channel-major (zeros here).
        opacity_logits: [N] opacity before the sigmoid.
        log_scales: [N, 3] log standard deviations, metres.
        quats: [N, 4] wxyz rotations (unnormalised).
        extras: other per-Gaussian properties by name, [N] each.
    """

    means: np.ndarray
    normals: np.ndarray
    f_dc: np.ndarray
    f_rest: np.ndarray
    opacity_logits: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def colors(self) -> np.ndarray:
        """[N, 3] RGB of the degree-0 term, 0.5 + C0 * f_dc (not clamped)."""
        return 0.5 + SH_C0 * self.f_dc

    @property
    def opacities(self) -> np.ndarray:
        """[N] opacities in (0, 1)."""
        return 1.0 / (1.0 + np.exp(-self.opacity_logits))


def _rows(name: str, value: np.ndarray | None, n: int, cols: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float32)
    if arr.ndim == 1 and 1 in cols:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] not in cols:
        raise ValidationError(name, f"shape {arr.shape}", " or ".join(f"[{n}, {c}]" for c in cols))
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "non-finite values", "finite values")
    return arr


def write_gaussian_ply(
    path: str | Path,
    means: np.ndarray,
    log_scales: np.ndarray,
    logit_opacities: np.ndarray,
    colors: np.ndarray,
    quats: np.ndarray | None = None,
    extras: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write Gaussians as a standard 3DGS .ply; returns the path.

    Args:
        path: destination file.
        means: [N, 3] centres, metres.
        log_scales: [N, 1] (isotropic, tiled to 3), [N, 2] (surfels, flat third axis) or [N, 3].
        logit_opacities: [N] or [N, 1] opacity logits.
        colors: [N, 3] RGB in [0, 1] (stored as SH degree 0).
        quats: [N, 4] wxyz rotations, or None for identity.
        extras: further per-Gaussian float properties by name, [N] each (or [N, K] -> name_0..K-1).

    Raises:
        ValidationError: naming the argument on a wrong shape or a non-finite value.
    """
    means = _rows("means", means, len(np.asarray(means)), (3,))
    n = len(means)
    scales = _rows("log_scales", log_scales, n, (1, 2, 3))
    if scales.shape[1] == 1:
        scales = np.repeat(scales, 3, axis=1)
    elif scales.shape[1] == 2:
        scales = np.concatenate([scales, np.full((n, 1), FLAT_LOG_SCALE, np.float32)], axis=1)
    opacity = _rows("logit_opacities", logit_opacities, n, (1,))[:, 0]
    f_dc = (_rows("colors", colors, n, (3,)) - 0.5) / SH_C0
    rot = (
        np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1))
        if quats is None
        else _rows("quats", quats, n, (4,))
    )
    columns: list[tuple[str, np.ndarray]] = [("x", means[:, 0]), ("y", means[:, 1]), ("z", means[:, 2])]
    columns += [(k, np.zeros(n, np.float32)) for k in ("nx", "ny", "nz")]
    columns += [(f"f_dc_{i}", f_dc[:, i]) for i in range(3)]
    columns += [(f"f_rest_{i}", np.zeros(n, np.float32)) for i in range(NUM_F_REST)]
    columns.append(("opacity", opacity))
    columns += [(f"scale_{i}", scales[:, i]) for i in range(3)]
    columns += [(f"rot_{i}", rot[:, i]) for i in range(4)]
    for name, value in (extras or {}).items():
        arr = np.asarray(value, dtype=np.float32)
        if arr.ndim not in (1, 2) or arr.shape[0] != n or not np.all(np.isfinite(arr)):
            raise ValidationError(f"extras.{name}", f"shape {arr.shape}", f"finite values, [{n}] or [{n}, K]")
        if arr.ndim == 1:
            columns.append((name, arr))
        else:
            columns += [(f"{name}_{i}", arr[:, i]) for i in range(arr.shape[1])]
    table = np.empty(n, dtype=[(name, "<f4") for name, _ in columns])
    for name, col in columns:
        table[name] = col
    return write_ply(path, table, comments=("3D Gaussian Splatting (octosplat)",))


_STANDARD = ("x", "y", "z", "nx", "ny", "nz", "opacity")


def read_gaussian_ply(path: str | Path) -> GaussianPly:
    """Read a 3DGS .ply (any SH degree; missing normals read as zeros).

    Raises:
        ValidationError: when a required property (x, y, z, f_dc_*, opacity, scale_*, rot_*) is missing.
    """
    v = read_ply(path)
    names = set(v.dtype.names or ())
    required = {
        "x",
        "y",
        "z",
        "opacity",
        *(f"f_dc_{i}" for i in range(3)),
        *(f"scale_{i}" for i in range(3)),
        *(f"rot_{i}" for i in range(4)),
    }
    if not required <= names:
        raise ValidationError("ply.properties", sorted(required - names), "the 3DGS properties")

    def stack(keys: list[str]) -> np.ndarray:
        return (
            np.stack([v[k].astype(np.float32) for k in keys], axis=1)
            if keys
            else np.zeros((len(v), 0), np.float32)
        )

    rest = sorted((k for k in names if k.startswith("f_rest_")), key=lambda k: int(k.split("_")[-1]))
    normals = stack(["nx", "ny", "nz"]) if {"nx", "ny", "nz"} <= names else np.zeros((len(v), 3), np.float32)
    known = set(_STANDARD) | set(rest) | {f"f_dc_{i}" for i in range(3)}
    known |= {f"scale_{i}" for i in range(3)} | {f"rot_{i}" for i in range(4)}
    return GaussianPly(
        means=stack(["x", "y", "z"]),
        normals=normals,
        f_dc=stack([f"f_dc_{i}" for i in range(3)]),
        f_rest=stack(rest),
        opacity_logits=v["opacity"].astype(np.float32),
        log_scales=stack([f"scale_{i}" for i in range(3)]),
        quats=stack([f"rot_{i}" for i in range(4)]),
        extras={k: np.asarray(v[k]) for k in v.dtype.names if k not in known},
    )


# ----------------------------------------------------------------------------- point clouds


def write_point_cloud_ply(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> Path:
    """Write a coloured point cloud ``x y z red green blue [label]``; returns the path.

    Args:
        path: destination file.
        points: [N, 3] metres.
        colors: [N, 3] uint8, or floats in [0, 1]; None writes grey.
        labels: [N] integer class ids, or None (no label property).
    """
    pts = _rows("points", points, len(np.asarray(points)), (3,))
    n = len(pts)
    if colors is None:
        rgb = np.full((n, 3), 128, np.uint8)
    else:
        c = np.asarray(colors)
        if c.shape != (n, 3):
            raise ValidationError("colors", f"shape {c.shape}", f"[{n}, 3]")
        rgb = (
            c
            if c.dtype == np.uint8
            else np.clip(np.rint(c.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        )
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (n,) or not np.issubdtype(lab.dtype, np.integer):
            raise ValidationError("labels", f"{lab.dtype} {lab.shape}", f"[{n}] integers")
        fields.append(("label", "<i4"))
    table = np.empty(n, dtype=fields)
    table["x"], table["y"], table["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    table["red"], table["green"], table["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    if labels is not None:
        table["label"] = lab
    return write_ply(path, table)


def read_point_cloud_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Points [N, 3] float32, colours [N, 3] uint8 (or None) and labels [N] int64 (or None)."""
    v = read_ply(path)
    names = set(v.dtype.names or ())
    pts = np.stack([v[k].astype(np.float32) for k in ("x", "y", "z")], axis=1)
    colors = (
        np.stack([v[k] for k in ("red", "green", "blue")], axis=1).astype(np.uint8)
        if {"red", "green", "blue"} <= names
        else None
    )
    labels = v["label"].astype(np.int64) if "label" in names else None
    return pts, colors, labels
