"""The de-facto 3D Gaussian Splatting .ply layout (Kerbl et al. 2023 / INRIA), for splat
viewers and other tools.

One `vertex` element, binary little-endian float32 properties in this order:
  x y z, nx ny nz (zeros, unused by 3DGS), f_dc_0..2, f_rest_0..f_rest_{3(C-1)-1},
  opacity (logit), scale_0..2 (natural log), rot_0..3 (quaternion w, x, y, z)
where C = (degree+1)^2. f_rest is channel-major: f_rest[c*(C-1) + j] is coefficient j+1 of
colour channel c (the order the reference trainer flattens its (N, 3, C-1) tensor in).

Our in-memory GaussianSplats hold linear scales and opacities (USD's convention), so the
log/logit conversions happen here, in float64. `read_gaussians_ply` returns scales and
opacities as float64 so that writing them back reproduces the file's float32 log/logit
values bit for bit (a float32 linear value cannot always do that: near opacity 0.5 the
logit has more precision than the opacity).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._common import UsdInputError
from .splats import GaussianSplats

_PLY_TYPES = {
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
    "uchar": "u1", "uint8": "u1", "char": "i1", "int8": "i1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
}


def ply_property_names(sh_degree: int) -> list[str]:
    rest_count = 3 * ((sh_degree + 1) ** 2 - 1)
    return (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(rest_count)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    )


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, np.float64)
    with np.errstate(divide="ignore"):
        return np.log(p) - np.log1p(-p)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, np.float64)))


def _unit_quaternions(quaternions: np.ndarray) -> np.ndarray:
    """Normalise, but leave quaternions that are already unit to float32 precision
    untouched (re-dividing by a norm of 1 +- 1e-8 could flip their last bits)."""
    norms = np.linalg.norm(quaternions.astype(np.float64), axis=1, keepdims=True)
    if np.all(np.abs(norms - 1.0) < 1e-6):
        return quaternions
    return (quaternions / norms).astype(np.float32)


def write_gaussians_ply(path: str | os.PathLike, splats: GaussianSplats) -> Path:
    """Write one set of Gaussians as a 3DGS .ply (atomically: temp file + rename)."""
    # Shapes and ranges are checked on a float32 copy; scales/opacities are then taken at
    # the caller's precision (float64 from read_gaussians_ply keeps the round trip exact).
    raw_scales = np.asarray(splats.scales, np.float64)
    raw_opacities = np.asarray(splats.opacities, np.float64)
    raw_orientations = np.asarray(splats.orientations, np.float32)
    splats = splats.checked("splats")
    degree = splats.sh_degree
    names = ply_property_names(degree)
    count = splats.count
    table = np.zeros(count, dtype=[(name, "<f4") for name in names])
    for axis, name in enumerate("xyz"):
        table[name] = splats.positions[:, axis]
    for channel in range(3):
        table[f"f_dc_{channel}"] = splats.sh_coefficients[:, 0, channel]
    higher = splats.sh_coefficients[:, 1:, :]  # (N, C-1, 3)
    per_channel = higher.shape[1]
    for channel in range(3):
        for j in range(per_channel):
            table[f"f_rest_{channel * per_channel + j}"] = higher[:, j, channel]
    # A float32 opacity of exactly 0 or 1 is a saturated sigmoid; the logit of the nearest
    # interior value keeps the file finite (viewers choke on inf).
    table["opacity"] = _logit(np.clip(raw_opacities, 2.0**-24, 1.0 - 2.0**-24)).astype(np.float32)
    log_scales = np.log(raw_scales).astype(np.float32)
    orientations = _unit_quaternions(raw_orientations)
    for axis in range(3):
        table[f"scale_{axis}"] = log_scales[:, axis]
    for component in range(4):
        table[f"rot_{component}"] = orientations[:, component]

    header = ["ply", "format binary_little_endian 1.0", f"element vertex {count}"]
    header += [f"property float {name}" for name in names]
    header += ["end_header"]
    target = Path(path).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.name}.tmp{os.getpid()}")
    try:
        with open(temporary, "wb") as stream:
            stream.write(("\n".join(header) + "\n").encode("ascii"))
            stream.write(table.tobytes())
        os.replace(temporary, target)
    finally:
        if temporary.exists():
            temporary.unlink()
    return target


def _read_header(stream, path) -> tuple[str, int, list[tuple[str, str]]]:
    if stream.readline().strip() != b"ply":
        raise UsdInputError(f"{path}: not a .ply file")
    file_format, count, properties, in_vertex = None, 0, [], False
    while True:
        line = stream.readline()
        if not line:
            raise UsdInputError(f"{path}: header has no end_header")
        words = line.decode("ascii").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            file_format = words[1]
        elif words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
            elif count and not properties:
                raise UsdInputError(f"{path}: vertex element must come first")
        elif words[0] == "property" and in_vertex:
            if words[1] == "list":
                raise UsdInputError(f"{path}: list properties in the vertex element are not 3DGS")
            if words[1] not in _PLY_TYPES:
                raise UsdInputError(f"{path}: unknown property type {words[1]}")
            properties.append((words[2], _PLY_TYPES[words[1]]))
    return file_format, count, properties


def read_gaussians_ply(path: str | os.PathLike) -> GaussianSplats:
    """Read a 3DGS .ply into GaussianSplats (linear scales/opacities, (w,x,y,z) rotations)."""
    with open(path, "rb") as stream:
        file_format, count, properties = _read_header(stream, path)
        if file_format == "ascii":
            values = np.loadtxt(stream, dtype=np.float64, max_rows=count, ndmin=2)
            table = {name: values[:, i] for i, (name, _) in enumerate(properties)}
        elif file_format in ("binary_little_endian", "binary_big_endian"):
            order = "<" if file_format == "binary_little_endian" else ">"
            dtype = np.dtype([(name, order + code) for name, code in properties])
            raw = stream.read(dtype.itemsize * count)
            if len(raw) != dtype.itemsize * count:
                raise UsdInputError(f"{path}: truncated ({len(raw)} of {dtype.itemsize * count} data bytes)")
            table = np.frombuffer(raw, dtype=dtype)
        else:
            raise UsdInputError(f"{path}: unsupported format {file_format}")
    names = {name for name, _ in properties}
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    missing = [name for name in required if name not in names]
    if missing:
        raise UsdInputError(f"{path}: missing 3DGS properties {missing}")
    rest_count = sum(1 for name in names if name.startswith("f_rest_"))
    coefficients = rest_count // 3 + 1
    if rest_count % 3 or int(round(np.sqrt(coefficients))) ** 2 != coefficients:
        raise UsdInputError(f"{path}: {rest_count} f_rest values is not a full SH degree")

    def column(name):
        return np.asarray(table[name], dtype=np.float32)

    sh = np.zeros((count, coefficients, 3), np.float32)
    for channel in range(3):
        sh[:, 0, channel] = column(f"f_dc_{channel}")
        for j in range(coefficients - 1):
            sh[:, j + 1, channel] = column(f"f_rest_{channel * (coefficients - 1) + j}")
    rotations = np.stack([column(f"rot_{i}") for i in range(4)], axis=1)
    log_scales = np.stack([column(f"scale_{i}") for i in range(3)], axis=1)
    return GaussianSplats(
        positions=np.stack([column(axis) for axis in "xyz"], axis=1),
        orientations=_unit_quaternions(rotations),
        scales=np.exp(log_scales.astype(np.float64)),
        opacities=_sigmoid(column("opacity")),
        sh_coefficients=sh,
    )
