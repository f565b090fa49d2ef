"""Loading and validating a capture folder (the input format of docs/capture-format.md).

`validate_capture(path)` returns every problem it finds as a list of `CaptureError`s (empty
when the capture is valid); `load_capture(path)` returns a `Capture` of numpy arrays or raises
the first problem. Each problem names the file it is about and says what is wrong, because the
person who reads it has to go and fix that file.

Everything here is plain numpy + the standard library: PLY and PNG are checked by small own
readers so that truncation and corruption are detected exactly (library readers tend to return
partial data), and the JSON Schema subset the manifest uses is checked by hand so no
`jsonschema` dependency is needed.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_NAME = "avatarbake-capture"
FORMAT_VERSION = 1
MANIFEST_NAME = "capture.json"

# A face counts as degenerate when its area is below this fraction of the mesh's median face
# area (scale-free, so it works for any garment size) ...
DEGENERATE_AREA_RATIO = 1e-6
# ... and a mesh fails when more than this fraction of its faces are degenerate. Tracked meshes
# from real captures have a handful of slivers; a whole collapsed region is a broken mesh.
DEGENERATE_FACE_TOLERANCE = 1e-3
# Rotations must satisfy |R^T R - I| <= this and det R > 0 (float32 round trips stay ~1e-7).
ROTATION_TOLERANCE = 1e-4
SKIN_WEIGHT_TOLERANCE = 1e-3
BARYCENTRIC_TOLERANCE = 1e-4


# capture.json, attachment.json and the like are manifests of a few kB to a few MB (a
# per-frame list for long clips); anything far above is not a capture file.
MAX_JSON_BYTES = 64_000_000


# A capture's frame rate and a garment vertex's distance off the body where it is attached:
# beyond these a value is a mistake (a time step of minutes, an attachment a metre off the body).
MIN_FPS, MAX_FPS = 1.0, 1000.0
MAX_NORMAL_OFFSET_M = 0.25


class CaptureError(Exception):
    """One problem with a capture: the file it is about and what is wrong with it."""

    def __init__(self, file: str | Path, problem: str):
        self.file = str(file)
        self.problem = problem
        super().__init__(f"{self.file}: {problem}")


# --------------------------------------------------------------------------------------------
# Data classes
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Camera:
    """OpenCV pinhole camera: x_cam = R @ x_world + t, pixel ~ K @ x_cam (y down, z forward)."""

    name: str
    width: int
    height: int
    K: np.ndarray  # (3, 3) float64
    R: np.ndarray  # (3, 3) float64, world -> camera
    t: np.ndarray  # (3,) float64
    distortion: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (-R^T t)."""
        return -self.R.T @ self.t

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(P, 3) world points -> (P, 2) pixel coordinates (no distortion)."""
        cam = points_world @ self.R.T + self.t
        pix = cam @ self.K.T
        return pix[:, :2] / pix[:, 2:3]

    def to_json(self) -> dict:
        out = {
            "name": self.name,
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, float).tolist(),
            "R": np.asarray(self.R, float).tolist(),
            "t": np.asarray(self.t, float).tolist(),
        }
        if len(self.distortion):
            out["distortion"] = np.asarray(self.distortion, float).tolist()
        return out


@dataclasses.dataclass
class Clip:
    """A named window of global frames [start, end] (inclusive) showing one motion."""

    name: str
    start: int
    end: int
    motion: str

    @property
    def frames(self) -> np.ndarray:
        return np.arange(self.start, self.end + 1)

    def to_json(self) -> dict:
        return {"name": self.name, "start": int(self.start), "end": int(self.end), "motion": self.motion}


@dataclasses.dataclass
class BodyRig:
    """A skinned body (the contents of body/rig.npz).

    Matrices are 4x4 for column vectors (p' = M @ [p, 1], translation in M[:3, 3]); UsdSkel
    stores the transpose. World transforms compose as world[j] = world[parent[j]] @ local[j].
    Joints are ordered so that parents[j] < j (the root has parent -1).
    """

    rest_vertices: np.ndarray  # (V, 3) float, the mesh in the bind pose
    faces: np.ndarray  # (F, 3) int, counter-clockwise seen from outside
    uv: np.ndarray  # (V, 2) float in [0, 1]
    joint_names: np.ndarray  # (J,) fixed-width unicode
    parents: np.ndarray  # (J,) int, -1 for the root
    bind_transforms: np.ndarray  # (J, 4, 4) joint world transforms in the bind pose
    rest_transforms: np.ndarray  # (J, 4, 4) joint local transforms in the bind pose
    skin_indices: np.ndarray  # (V, K) int joint ids
    skin_weights: np.ndarray  # (V, K) float, rows sum to 1
    local_transforms: np.ndarray | None = None  # (N, J, 4, 4) per-frame joint local transforms

    @property
    def num_joints(self) -> int:
        return len(self.parents)


@dataclasses.dataclass
class Attachment:
    """Garment vertices that ride on body triangles (see $defs/attachmentFile)."""

    vertex_ids: np.ndarray  # (A,) int garment vertex ids
    body_faces: np.ndarray  # (A,) int body triangle ids
    barycentric: np.ndarray  # (A, 3) float, rows sum to 1
    normal_offset: np.ndarray  # (A,) float metres along the body triangle's unit normal

    def positions(self, body_vertices: np.ndarray, body_faces: np.ndarray) -> np.ndarray:
        """Where the attached vertices are for a body pose: (Vb, 3) -> (A, 3)."""
        tri = body_vertices[body_faces[self.body_faces]]  # (A, 3, 3)
        on_surface = np.einsum("ak,akc->ac", self.barycentric, tri)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-20)
        return on_surface + self.normal_offset[:, None] * normal

    def to_json(self) -> dict:
        return {
            "vertex_ids": np.asarray(self.vertex_ids, int).tolist(),
            "body_faces": np.asarray(self.body_faces, int).tolist(),
            "barycentric": np.asarray(self.barycentric, float).tolist(),
            "normal_offset": np.asarray(self.normal_offset, float).tolist(),
        }


@dataclasses.dataclass
class Capture:
    """A loaded, validated capture. Per-frame arrays are indexed by frame - frame_start."""

    root: Path
    fps: float
    frame_start: int
    frame_end: int
    up_axis: str
    meters_per_unit: float
    cameras: dict[str, Camera]  # the cameras listed in the manifest, in manifest order
    clips: list[Clip]
    garment_frames: np.ndarray  # (N, Vg, 3) float64
    garment_faces: np.ndarray  # (Fg, 3) int64
    garment_uv: np.ndarray | None  # (Vg, 2)
    attachment: Attachment
    body_rig: BodyRig | None  # with local_transforms (N, J, 4, 4)
    body_frames: np.ndarray | None  # (N, Vb, 3) from body/<frame>.ply, if present
    body_faces: np.ndarray  # (Fb, 3) the body topology (rig or meshes; they must agree)
    image_paths: dict[str, list[Path]]  # camera -> N paths
    mask_paths: dict[str, list[Path]] | None

    @property
    def frames(self) -> np.ndarray:
        return np.arange(self.frame_start, self.frame_end + 1)

    @property
    def num_frames(self) -> int:
        return self.frame_end - self.frame_start + 1

    def body_vertex_frames(self) -> np.ndarray:
        """(N, Vb, 3) body vertices per frame: the mesh sequence if there is one, else the rig
        posed with linear blend skinning."""
        if self.body_frames is not None:
            return self.body_frames
        from .skinning import pose_vertices

        rig = self.body_rig
        return pose_vertices(rig.rest_vertices, rig.skin_indices, rig.skin_weights, rig.bind_transforms,
                             rig.parents, rig.local_transforms)

    def clip(self, name: str) -> Clip:
        for clip in self.clips:
            if clip.name == name:
                return clip
        raise KeyError(f"capture has no clip {name!r} (clips: {[c.name for c in self.clips]})")

    def frame_index(self, frame: int) -> int:
        """Index into the per-frame arrays for a global frame number."""
        if not self.frame_start <= frame <= self.frame_end:
            raise IndexError(f"frame {frame} outside {self.frame_start}..{self.frame_end}")
        return frame - self.frame_start

    def read_image(self, camera: str, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB (or (H, W, 4) RGBA if the file has alpha)."""
        import cv2

        img = cv2.imread(str(self.image_paths[camera][self.frame_index(frame)]), cv2.IMREAD_UNCHANGED)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
        return img

    def read_mask(self, camera: str, frame: int) -> np.ndarray:
        """(H, W) bool: True where the subject is."""
        import cv2

        if self.mask_paths is None:
            raise KeyError("capture has no masks")
        img = cv2.imread(str(self.mask_paths[camera][self.frame_index(frame)]), cv2.IMREAD_UNCHANGED)
        if img.ndim == 3:
            img = img[..., 0]
        return img > 127


def frame_file_name(frame: int, suffix: str) -> str:
    return f"{frame:06d}{suffix}"


# --------------------------------------------------------------------------------------------
# JSON Schema subset
# --------------------------------------------------------------------------------------------

SUPPORTED_SCHEMA_KEYWORDS = {
    # checked
    "$ref", "type", "const", "enum", "properties", "required", "additionalProperties", "items",
    "minItems", "maxItems", "uniqueItems", "minimum", "maximum", "exclusiveMinimum",
    "exclusiveMaximum", "minLength", "maxLength", "pattern", "anyOf",
    # annotations only
    "$schema", "$id", "$defs", "$comment", "title", "description",
}

_JSON_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def load_capture_schema() -> dict:
    """The JSON Schema of capture.json (its $defs also cover cameras.json and attachment.json)."""
    from importlib import resources

    return json.loads(resources.files("schemas").joinpath("capture.schema.json").read_text())


def check_json_schema(value: Any, schema: dict, root: dict | None = None, where: str = "") -> list[str]:
    """Check `value` against the JSON Schema subset in SUPPORTED_SCHEMA_KEYWORDS.

    Returns human-readable problems such as "cameras[2].K[0]: expected 3 items, got 2".
    """
    root = schema if root is None else root
    here = where or "(top level)"
    unknown = set(schema) - SUPPORTED_SCHEMA_KEYWORDS
    if unknown:  # a schema edit must not silently stop being enforced
        raise ValueError(f"schema at {here} uses unsupported keywords {sorted(unknown)}")
    if "$ref" in schema:
        ref = schema["$ref"]
        if not ref.startswith("#/"):
            raise ValueError(f"only local $ref is supported, got {ref!r}")
        target: Any = root
        for part in ref[2:].split("/"):
            target = target[part]
        return check_json_schema(value, target, root, where)

    problems: list[str] = []
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_JSON_TYPES[t](value) for t in types):
            return [f"{here}: expected {' or '.join(types)}, got {type(value).__name__} {value!r:.60}"]
    if "const" in schema and not _json_equal(value, schema["const"]):
        problems.append(f"{here}: must be {schema['const']!r}, got {value!r:.60}")
    if "enum" in schema and not any(_json_equal(value, e) for e in schema["enum"]):
        problems.append(f"{here}: must be one of {schema['enum']!r}, got {value!r:.60}")
    if _JSON_TYPES["number"](value):
        if "minimum" in schema and value < schema["minimum"]:
            problems.append(f"{here}: must be >= {schema['minimum']}, got {value}")
        if "maximum" in schema and value > schema["maximum"]:
            problems.append(f"{here}: must be <= {schema['maximum']}, got {value}")
        if "exclusiveMinimum" in schema and not value > schema["exclusiveMinimum"]:
            problems.append(f"{here}: must be > {schema['exclusiveMinimum']}, got {value}")
        if "exclusiveMaximum" in schema and not value < schema["exclusiveMaximum"]:
            problems.append(f"{here}: must be < {schema['exclusiveMaximum']}, got {value}")
    if isinstance(value, str):
        if "minLength" in schema and len(value) < schema["minLength"]:
            problems.append(f"{here}: must have at least {schema['minLength']} characters")
        if "maxLength" in schema and len(value) > schema["maxLength"]:
            problems.append(f"{here}: must have at most {schema['maxLength']} characters")
        if "pattern" in schema and not re.search(schema["pattern"], value):
            problems.append(f"{here}: {value!r} does not match {schema['pattern']!r}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            problems.append(f"{here}: expected at least {schema['minItems']} items, got {len(value)}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            problems.append(f"{here}: expected at most {schema['maxItems']} items, got {len(value)}")
        if schema.get("uniqueItems"):
            seen = [json.dumps(v, sort_keys=True) for v in value]
            duplicates = sorted({s for s in seen if seen.count(s) > 1})
            if duplicates:
                problems.append(f"{here}: items must be unique, repeated: {', '.join(duplicates)}")
        if "items" in schema:
            for i, item in enumerate(value):
                problems += check_json_schema(item, schema["items"], root, f"{where}[{i}]")
    if isinstance(value, dict):
        for key in schema.get("required", []):
            if key not in value:
                problems.append(f"{here}: missing required key {key!r}")
        properties = schema.get("properties", {})
        for key, item in value.items():
            sub = f"{where}.{key}" if where else key
            if key in properties:
                problems += check_json_schema(item, properties[key], root, sub)
            elif schema.get("additionalProperties") is False:
                problems.append(f"{here}: unknown key {key!r} (allowed: {', '.join(properties)})")
            elif isinstance(schema.get("additionalProperties"), dict):
                problems += check_json_schema(item, schema["additionalProperties"], root, sub)
    if "anyOf" in schema:
        branches = [check_json_schema(value, s, root, where) for s in schema["anyOf"]]
        if all(branches):
            problems.append(f"{here}: must satisfy one of: " + " | ".join("; ".join(b) for b in branches))
    return problems


def _json_equal(a: Any, b: Any) -> bool:
    if isinstance(a, bool) != isinstance(b, bool):
        return False
    return a == b


# --------------------------------------------------------------------------------------------
# PLY (triangle meshes) — own reader so truncation is an error, not a silently short array
# --------------------------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_UV_NAMES = [("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t")]


@dataclasses.dataclass
class PlyMesh:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray | None  # (V, 2) float64 when the file has per-vertex UVs


def write_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None) -> None:
    """Binary little-endian PLY: float32 x y z [s t], faces as uchar count + int32 indices."""
    vertices = np.asarray(vertices, np.float32)
    faces = np.asarray(faces)
    columns = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if uv is not None:
        columns += [("s", "<f4"), ("t", "<f4")]
    vertex_data = np.empty(len(vertices), dtype=columns)
    vertex_data["x"], vertex_data["y"], vertex_data["z"] = vertices.T
    if uv is not None:
        vertex_data["s"], vertex_data["t"] = np.asarray(uv, np.float32).T
    face_data = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_data["n"] = 3
    face_data["i"] = faces
    header = ["ply", "format binary_little_endian 1.0", "comment avatarbake capture",
              f"element vertex {len(vertices)}"]
    header += [f"property float {name}" for name, _ in columns]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vertex_data.tobytes())
        f.write(face_data.tobytes())


def read_ply(path: str | Path) -> PlyMesh:
    """Read a triangle-mesh PLY (ascii or binary). Raises CaptureError on anything malformed."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CaptureError(path, f"cannot read mesh file ({exc.strerror})") from None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise CaptureError(path, "not a PLY file (no 'ply' magic or no 'end_header')")
    body_start = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    header_lines = data[:end].decode("ascii", "replace").replace("\r", "").split("\n")[1:]
    fmt = None
    elements: list[dict] = []
    for line in header_lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append({"name": words[1], "count": int(words[2]), "props": []})
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1]["props"].append(("list", words[2], words[3], words[4]))
            else:
                elements[-1]["props"].append(("scalar", words[1], words[2]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CaptureError(path, f"unsupported PLY format {fmt!r}")
    names = [e["name"] for e in elements]
    if "vertex" not in names:
        raise CaptureError(path, "PLY has no vertex element")
    payload = data[body_start:]
    if fmt == "ascii":
        values = _read_ply_ascii(path, payload, elements)
    else:
        values = _read_ply_binary(path, payload, elements, "<" if fmt == "binary_little_endian" else ">")
    vertex = values["vertex"]
    if not all(c in vertex.dtype.names for c in "xyz"):
        raise CaptureError(path, "PLY vertex element lacks x, y or z")
    vertices = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    uv = None
    for su, sv in _UV_NAMES:
        if su in vertex.dtype.names and sv in vertex.dtype.names:
            uv = np.stack([vertex[su], vertex[sv]], axis=1).astype(np.float64)
            break
    faces = values.get("face", np.zeros((0, 3), np.int64))
    return PlyMesh(vertices, faces, uv)


def _read_ply_binary(path: Path, payload: bytes, elements: list[dict], order: str) -> dict:
    out = {}
    offset = 0
    for element in elements:
        count = element["count"]
        lists = [p for p in element["props"] if p[0] == "list"]
        if not lists:
            dtype = np.dtype([(p[2], order + _PLY_TYPES[p[1]]) for p in element["props"]])
            need = dtype.itemsize * count
            if len(payload) - offset < need:
                raise CaptureError(path, f"truncated: element '{element['name']}' needs {need} bytes, "
                                         f"file has {len(payload) - offset} left")
            out[element["name"]] = np.frombuffer(payload, dtype, count, offset)
            offset += need
            continue
        if element["name"] != "face" or len(element["props"]) != 1:
            raise CaptureError(path, f"unsupported PLY element '{element['name']}' with list properties")
        _, count_type, index_type, _ = lists[0]
        # Triangles only: every row is [3, i, j, k], so the rows have one fixed size.
        dtype = np.dtype([("n", order + _PLY_TYPES[count_type]), ("i", order + _PLY_TYPES[index_type], (3,))])
        need = dtype.itemsize * count
        if len(payload) - offset < need:
            raise CaptureError(path, f"truncated: {count} faces need {need} bytes, "
                                     f"file has {len(payload) - offset} left")
        rows = np.frombuffer(payload, dtype, count, offset)
        if count and np.any(rows["n"] != 3):
            raise CaptureError(path, "faces must all be triangles (found a face with "
                                     f"{int(rows['n'][rows['n'] != 3][0])} corners, or a corrupt face list)")
        out["face"] = rows["i"].astype(np.int64)
        offset += need
    return out


def _read_ply_ascii(path: Path, payload: bytes, elements: list[dict]) -> dict:
    lines = [ln for ln in payload.decode("ascii", "replace").split("\n") if ln.strip()]
    out = {}
    row = 0
    for element in elements:
        count = element["count"]
        if len(lines) - row < count:
            raise CaptureError(path, f"truncated: element '{element['name']}' needs {count} lines, "
                                     f"file has {len(lines) - row} left")
        chunk = lines[row:row + count]
        row += count
        if element["name"] == "face":
            try:
                rows = [list(map(int, ln.split())) for ln in chunk]
            except ValueError:
                raise CaptureError(path, "face line is not integers") from None
            if any(len(r) != 4 or r[0] != 3 for r in rows):
                raise CaptureError(path, "faces must all be triangles ('3 i j k' per line)")
            out["face"] = np.array([r[1:] for r in rows], np.int64).reshape(-1, 3)
        else:
            names = [p[2] for p in element["props"] if p[0] == "scalar"]
            try:
                table = np.array([[float(w) for w in ln.split()] for ln in chunk], np.float64)
            except ValueError:
                raise CaptureError(path, f"element '{element['name']}' has a non-numeric value") from None
            if table.size and table.shape[1:] != (len(names),):
                raise CaptureError(path, f"element '{element['name']}' rows do not have {len(names)} values")
            table = table.reshape(count, len(names))
            out[element["name"]] = np.rec.fromarrays(table.T, names=names) if count else \
                np.zeros(0, [(n, "f8") for n in names])
    return out


# --------------------------------------------------------------------------------------------
# PNG — structural check (signature, chunk CRCs, IEND, inflatable image data of the right size)
# --------------------------------------------------------------------------------------------

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


# The largest image a capture may hold (16k x 16k pixels): its declared size is checked before
# anything is inflated, and inflating stops at the size the header declares.
MAX_IMAGE_PIXELS = 16384 * 16384
# What each role's PNGs must be: 8 bits a channel; images RGB or RGBA (colour type 2 or 6), masks
# any 8-bit layout (their first channel is read).
_PNG_COLOR_NAMES = {0: "grey", 2: "RGB", 3: "palette", 4: "grey+alpha", 6: "RGBA"}
_ROLE_COLORS = {"image": (2, 6), "mask": (0, 2, 4, 6)}


def png_size(path: str | Path, role: str | None = None) -> tuple[int, int]:
    """(width, height) of a PNG after checking that the whole file decodes.

    Walking the chunks and inflating the image data catches truncated, corrupted and
    non-PNG files without decoding pixels, which keeps validating thousands of images fast.
    role 'image' or 'mask' also checks the bit depth and channel layout the format asks for.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CaptureError(path, f"cannot read image ({exc.strerror})") from None
    if not data.startswith(_PNG_SIGNATURE):
        raise CaptureError(path, "unreadable image: not a PNG file (bad signature)")
    pos = len(_PNG_SIGNATURE)
    width = height = None
    idat = []
    seen_end = False
    while pos < len(data):
        if pos + 8 > len(data):
            raise CaptureError(path, "unreadable image: truncated PNG chunk header")
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        chunk = data[pos + 8:pos + 8 + length]
        crc = data[pos + 8 + length:pos + 12 + length]
        if len(chunk) != length or len(crc) != 4:
            raise CaptureError(path, f"unreadable image: truncated PNG ({kind.decode('latin1')} chunk cut short)")
        if zlib.crc32(kind + chunk) != struct.unpack(">I", crc)[0]:
            raise CaptureError(path, f"unreadable image: corrupt PNG ({kind.decode('latin1')} chunk CRC mismatch)")
        if kind == b"IHDR":
            if length != 13:
                raise CaptureError(path, "unreadable image: PNG header (IHDR) is not 13 bytes")
            width, height, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", chunk)
            if width == 0 or height == 0 or width * height > MAX_IMAGE_PIXELS:
                raise CaptureError(path, f"image declares {width}x{height} pixels; at most "
                                         f"{MAX_IMAGE_PIXELS} pixels (16384 x 16384) are allowed")
            if role is not None:
                layout = f"{depth}-bit {_PNG_COLOR_NAMES.get(color, f'colour type {color}')}"
                if depth != 8:
                    raise CaptureError(path, f"{role} is {layout}; the capture format needs 8 bits a channel")
                if color not in _ROLE_COLORS[role]:
                    wanted = " or ".join(_PNG_COLOR_NAMES[c] for c in _ROLE_COLORS[role])
                    raise CaptureError(path, f"{role} is {layout}; the capture format needs {wanted}")
        elif kind == b"IDAT":
            idat.append(chunk)
        elif kind == b"IEND":
            seen_end = True
            break
        pos += 12 + length
    if width is None or not seen_end or not idat:
        raise CaptureError(path, "unreadable image: PNG lacks IHDR, IDAT or IEND (truncated?)")
    expected = None
    if interlace == 0 and color in _PNG_CHANNELS:
        expected = (1 + math.ceil(width * _PNG_CHANNELS[color] * depth / 8)) * height
    try:
        # inflate no further than the declared size (one byte more tells a longer stream)
        inflater = zlib.decompressobj()
        raw = inflater.decompress(b"".join(idat), (expected + 1) if expected else 0)
    except zlib.error as exc:
        raise CaptureError(path, f"unreadable image: PNG image data does not inflate ({exc})") from None
    if expected is not None:
        row_bytes = expected // height
        if len(raw) != row_bytes * height:
            raise CaptureError(path, f"unreadable image: PNG image data has {len(raw)} bytes, "
                                     f"{width}x{height} needs {row_bytes * height}")
    return width, height


# --------------------------------------------------------------------------------------------
# Validation + loading
# --------------------------------------------------------------------------------------------


def validate_capture(path: str | Path) -> list[CaptureError]:
    """Every problem found in the capture at `path` (empty list: valid)."""
    reader = _CaptureReader(Path(path))
    reader.run()
    return reader.problems


def load_capture(path: str | Path) -> Capture:
    """Load a capture; raises the first CaptureError found (all of them in `.problems`)."""
    reader = _CaptureReader(Path(path))
    capture = reader.run()
    if reader.problems:
        error = reader.problems[0]
        if len(reader.problems) > 1:
            error = CaptureError(error.file, f"{error.problem} (and {len(reader.problems) - 1} more problems)")
        error.problems = list(reader.problems)
        raise error
    assert capture is not None
    return capture


class _Stop(Exception):
    """A problem that makes the rest of one part of the capture impossible to check."""


class _CaptureReader:
    def __init__(self, root: Path):
        self.root = root
        self.problems: list[CaptureError] = []

    # --- helpers ---------------------------------------------------------------------------
    def problem(self, file: Path | str, text: str) -> None:
        self.problems.append(CaptureError(self.rel(file), text))

    def rel(self, file: Path | str) -> str:
        file = Path(file)
        try:
            return str(Path(self.root.name) / file.relative_to(self.root))
        except ValueError:
            return str(file)

    def inside(self, relative: str, what: str) -> Path:
        """Resolve a manifest path, refusing anything that leaves the capture folder."""
        manifest = self.root / MANIFEST_NAME
        pure = Path(relative)
        if pure.is_absolute() or relative.startswith(("/", "\\")):
            self.problem(manifest, f"paths.{what} = {relative!r} is absolute; paths must be relative to the capture folder")
            raise _Stop
        if ".." in pure.parts:
            self.problem(manifest, f"paths.{what} = {relative!r} uses '..' and would leave the capture folder")
            raise _Stop
        return self.checked_inside(self.root / pure, manifest, f"paths.{what} = {relative!r}")

    def checked_inside(self, path: Path, report_file: Path, label: str) -> Path:
        resolved = path.resolve()
        if not resolved.is_relative_to(self.root.resolve()):
            self.problem(report_file, f"{label} resolves to {resolved}, outside the capture folder "
                                      "(symlink leading out?); refusing to read it")
            raise _Stop
        return path

    def read_json(self, path: Path, what: str) -> Any:
        if not path.is_file():
            self.problem(path, f"missing {what}")
            raise _Stop
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            self.problem(path, f"{what} is {size / 1e6:.0f} MB; the format's JSON files are small "
                               f"(at most {MAX_JSON_BYTES // 1_000_000} MB): refusing to parse it")
            raise _Stop
        try:
            return json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            self.problem(path, f"{what} is not valid JSON ({exc})")
            raise _Stop from None
        except RecursionError:
            self.problem(path, f"{what} is nested too deeply to be a capture file")
            raise _Stop from None

    def schema_problems(self, path: Path, value: Any, definition: str | None) -> bool:
        schema = load_capture_schema()
        sub = schema if definition is None else {"$ref": f"#/$defs/{definition}"}
        try:
            found = check_json_schema(value, sub, schema)
        except RecursionError:
            found = ["nested too deeply to be a capture file"]
        for text in found:
            self.problem(path, text)
        return not found

    # --- the whole capture -----------------------------------------------------------------
    def run(self) -> Capture | None:
        if not self.root.is_dir():
            self.problem(self.root, "capture folder does not exist")
            return None
        try:
            manifest = self.read_manifest()
            paths = {key: self.inside(value, key) for key, value in manifest["paths"].items()}
        except _Stop:
            return None
        self.fps = float(manifest["fps"])
        if not MIN_FPS <= self.fps <= MAX_FPS:
            self.problem(self.root / MANIFEST_NAME, f"fps {self.fps:g} is outside {MIN_FPS:g}..{MAX_FPS:g} frames a second")
            return None
        self.start, self.end = manifest["frames"]["start"], manifest["frames"]["end"]
        self.frames = list(range(self.start, self.end + 1))
        clips = self.read_clips(manifest)
        parts: dict[str, Any] = {}
        listed = manifest["cameras"]
        if listed:
            for key in ("cameras", "images"):
                if key not in paths:
                    self.problem(self.root / MANIFEST_NAME, f"paths.{key} is required when 'cameras' lists cameras "
                                                            f"(an empty 'cameras' list makes a physics-only capture)")
            if self.problems:
                return None
        elif "masks" in paths:
            self.problem(self.root / MANIFEST_NAME, "paths.masks is given but 'cameras' is empty (no images to mask)")
            return None
        for name, step in [
            ("cameras", lambda: self.read_cameras(paths["cameras"], listed) if listed else {}),
            ("garment", lambda: self.read_garment(paths["garment"], paths.get("garment_uv"))),
            ("rig", lambda: self.read_rig(paths["body_rig"]) if "body_rig" in paths else None),
            ("body_meshes", lambda: self.read_body_meshes(paths["body_meshes"]) if "body_meshes" in paths else None),
            ("images", lambda: self.read_images(paths["images"], listed, parts.get("cameras"), "image")
                if listed else {}),
            ("masks", lambda: self.read_images(paths["masks"], manifest["cameras"], parts.get("cameras"), "mask")
                if "masks" in paths else None),
        ]:
            try:
                parts[name] = step()
            except _Stop:
                parts[name] = None
        body_faces = self.body_topology(parts["rig"], parts["body_meshes"], paths)
        garment = parts["garment"]
        attachment = None
        try:
            attachment = self.read_attachment(paths["attachment"], garment, body_faces)
        except _Stop:
            pass
        if self.problems:
            return None
        garment_frames, garment_faces, garment_uv = garment
        body_frames = parts["body_meshes"][0] if parts["body_meshes"] is not None else None
        return Capture(
            root=self.root, fps=self.fps, frame_start=self.start, frame_end=self.end,
            up_axis=manifest["upAxis"], meters_per_unit=float(manifest["metersPerUnit"]),
            cameras=parts["cameras"], clips=clips, garment_frames=garment_frames,
            garment_faces=garment_faces, garment_uv=garment_uv, attachment=attachment,
            body_rig=parts["rig"], body_frames=body_frames, body_faces=body_faces,
            image_paths=parts["images"], mask_paths=parts["masks"],
        )

    def read_manifest(self) -> dict:
        path = self.root / MANIFEST_NAME
        manifest = self.read_json(path, "capture manifest")
        if not self.schema_problems(path, manifest, None):
            raise _Stop
        if manifest["frames"]["end"] < manifest["frames"]["start"]:
            self.problem(path, f"frames.end {manifest['frames']['end']} is before frames.start {manifest['frames']['start']}")
            raise _Stop
        return manifest

    def read_clips(self, manifest: dict) -> list[Clip]:
        path = self.root / MANIFEST_NAME
        clips = [Clip(c["name"], c["start"], c["end"], c["motion"]) for c in manifest["clips"]]
        names = [c.name for c in clips]
        for name in sorted({n for n in names if names.count(n) > 1}):
            self.problem(path, f"clip name {name!r} is used more than once")
        for clip in clips:
            if clip.end < clip.start:
                self.problem(path, f"clip {clip.name!r} ends ({clip.end}) before it starts ({clip.start})")
            elif clip.start < self.start or clip.end > self.end:
                self.problem(path, f"clip {clip.name!r} frames {clip.start}..{clip.end} are outside the "
                                   f"capture's frames {self.start}..{self.end}")
        ordered = sorted(clips, key=lambda c: c.start)
        for a, b in zip(ordered, ordered[1:]):
            if b.start <= a.end:
                self.problem(path, f"clips {a.name!r} ({a.start}..{a.end}) and {b.name!r} ({b.start}..{b.end}) overlap")
        return clips

    def read_cameras(self, path: Path, listed: list[str]) -> dict[str, Camera]:
        document = self.read_json(path, "camera file")
        if not self.schema_problems(path, document, "camerasFile"):
            raise _Stop
        defined: dict[str, Camera] = {}
        for entry in document["cameras"]:
            name = entry["name"]
            if name in defined:
                self.problem(path, f"camera {name!r} is defined more than once")
                continue
            K = np.array(entry["K"], np.float64)
            R = np.array(entry["R"], np.float64)
            t = np.array(entry["t"], np.float64)
            if not np.all(np.isfinite(R)):
                self.problem(path, f"camera {name!r}: rotation R has non-finite entries")
            else:
                error = np.abs(R.T @ R - np.eye(3)).max()
                if error > ROTATION_TOLERANCE or np.linalg.det(R) <= 0:
                    self.problem(path, f"camera {name!r}: rotation R is not orthonormal with det +1 "
                                       f"(max |R^T R - I| = {error:.2e}, det = {np.linalg.det(R):.4f})")
            if not np.all(np.isfinite(t)):
                self.problem(path, f"camera {name!r}: translation t has non-finite entries")
            if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
                self.problem(path, f"camera {name!r}: K must be finite with fx, fy > 0 and last row [0, 0, 1]")
            defined[name] = Camera(name, entry["width"], entry["height"], K, R, t,
                                   np.array(entry.get("distortion", []), np.float64))
        manifest = self.root / MANIFEST_NAME
        for name in listed:
            if name not in defined:
                self.problem(manifest, f"camera {name!r} is referenced but not defined in {self.rel(path)}")
        return {name: defined[name] for name in listed if name in defined}

    def read_mesh_sequence(self, folder: Path, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Read <folder>/<frame>.ply for every frame; they must share one topology."""
        if not folder.is_dir():
            self.problem(folder, f"missing {what} folder")
            raise _Stop
        frames, faces, uv, reference = [], None, None, None
        for frame in self.frames:
            path = folder / frame_file_name(frame, ".ply")
            if not path.exists():
                self.problem(path, f"missing frame {frame}: {what} mesh not found")
                continue
            try:
                self.checked_inside(path, path, "mesh file")
                mesh = read_ply(path)
            except _Stop:
                continue
            except CaptureError as exc:
                self.problem(path, exc.problem)
                continue
            if reference is None:
                reference, faces, uv = path, mesh.faces, mesh.uv
                self.check_faces(path, faces, len(mesh.vertices), what)
            elif len(mesh.vertices) != len(frames[0]) or (len(mesh.faces) and not np.array_equal(mesh.faces, faces)):
                # (a later frame may leave out its faces: it then shares the first frame's)
                self.problem(path, f"{what} topology changes: {len(mesh.vertices)} vertices / "
                                   f"{len(mesh.faces)} faces here vs {len(frames[0])} / {len(faces)} in "
                                   f"{self.rel(reference)} (every frame must have the same vertices and faces)")
                continue
            bad = ~np.isfinite(mesh.vertices).all(axis=1)
            if bad.any():
                self.problem(path, f"{what} has {int(bad.sum())} non-finite (NaN/inf) vertices, "
                                   f"first is vertex {int(np.flatnonzero(bad)[0])}")
                continue
            self.check_degenerate(path, mesh.vertices, faces, what)
            frames.append(mesh.vertices)
        if len(frames) != len(self.frames):
            raise _Stop
        return np.stack(frames), faces, uv

    def check_faces(self, path: Path, faces: np.ndarray, num_vertices: int, what: str) -> None:
        if len(faces) == 0:
            self.problem(path, f"{what} has no faces")
            raise _Stop
        if faces.min() < 0 or faces.max() >= num_vertices:
            self.problem(path, f"{what} face indices must be in 0..{num_vertices - 1}, "
                               f"found {int(faces.min())}..{int(faces.max())}")
            raise _Stop

    def check_degenerate(self, path: Path, vertices: np.ndarray, faces: np.ndarray, what: str) -> None:
        tri = vertices[faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        threshold = DEGENERATE_AREA_RATIO * max(float(np.median(area)), 1e-30)
        degenerate = area <= threshold
        allowed = int(DEGENERATE_FACE_TOLERANCE * len(faces))
        if degenerate.sum() > allowed:
            self.problem(path, f"{what} has {int(degenerate.sum())} zero-area faces (area <= "
                               f"{threshold:.3g}, first is face {int(np.flatnonzero(degenerate)[0])}); "
                               f"at most {allowed} are tolerated")

    def read_garment(self, folder: Path, uv_path: Path | None):
        frames, faces, ply_uv = self.read_mesh_sequence(folder, "garment")
        uv = ply_uv
        if uv_path is not None:
            uv = self.read_npy(uv_path, "garment UVs")
            if uv.shape != (frames.shape[1], 2) or not np.isfinite(uv).all():
                self.problem(uv_path, f"garment UVs must be a finite ({frames.shape[1]}, 2) array, got {uv.shape}")
                raise _Stop
        return frames, faces, uv

    def read_npy(self, path: Path, what: str) -> np.ndarray:
        if not path.is_file():
            self.problem(path, f"missing {what}")
            raise _Stop
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            self.problem(path, f"cannot read {what} ({exc})")
            raise _Stop from None

    def read_rig(self, path: Path) -> BodyRig:
        if not path.is_file():
            self.problem(path, "missing body rig")
            raise _Stop
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {key: npz[key] for key in npz.files}
        except (OSError, ValueError, EOFError, zlib.error, zipfile.BadZipFile) as exc:
            self.problem(path, f"cannot read body rig ({exc})")
            raise _Stop from None
        required = {"rest_vertices": 2, "faces": 2, "uv": 2, "joint_names": 1, "parents": 1,
                    "bind_transforms": 3, "rest_transforms": 3, "skin_indices": 2, "skin_weights": 2,
                    "local_transforms": 4}
        missing = [k for k in required if k not in arrays]
        if missing:
            self.problem(path, f"body rig lacks arrays {missing}")
            raise _Stop
        for key, ndim in required.items():
            if arrays[key].ndim != ndim:
                self.problem(path, f"body rig array {key!r} must have {ndim} dimensions, has shape {arrays[key].shape}")
                raise _Stop
        a = arrays
        V, J, N = len(a["rest_vertices"]), len(a["parents"]), len(self.frames)
        shapes = {"rest_vertices": (V, 3), "uv": (V, 2), "joint_names": (J,), "bind_transforms": (J, 4, 4),
                  "rest_transforms": (J, 4, 4), "skin_weights": a["skin_indices"].shape}
        for key, shape in shapes.items():
            if a[key].shape != shape:
                self.problem(path, f"body rig array {key!r} has shape {a[key].shape}, expected {shape}")
                raise _Stop
        if a["joint_names"].dtype.kind != "U":
            self.problem(path, "body rig joint_names must be a fixed-width unicode array")
        if len(a["skin_indices"]) != V:
            self.problem(path, f"skin_indices has {len(a['skin_indices'])} rows for {V} vertices")
            raise _Stop
        if a["local_transforms"].shape[1:] != (J, 4, 4):
            self.problem(path, f"local_transforms has shape {a['local_transforms'].shape}, expected (N, {J}, 4, 4)")
            raise _Stop
        if len(a["local_transforms"]) != N:
            self.problem(path, f"missing frames: local_transforms has {len(a['local_transforms'])} frames, "
                               f"the capture has {N} ({self.start}..{self.end})")
            raise _Stop
        for key in ("rest_vertices", "uv", "bind_transforms", "rest_transforms", "skin_weights", "local_transforms"):
            if not np.isfinite(a[key]).all():
                where = np.argwhere(~np.isfinite(a[key]))[0].tolist()
                self.problem(path, f"body rig array {key!r} has non-finite (NaN/inf) values, first at {where}")
                raise _Stop
        self.check_faces(path, a["faces"], V, "body rig")
        self.check_degenerate(path, a["rest_vertices"], a["faces"], "body rig")
        parents = a["parents"].astype(np.int64)
        if parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, J)):
            self.problem(path, "parents must be -1 for joint 0 and parents[j] < j for every other joint")
        if a["skin_indices"].min() < 0 or a["skin_indices"].max() >= J:
            self.problem(path, f"skin_indices must be joint ids in 0..{J - 1}")
        sums = a["skin_weights"].sum(axis=1)
        if np.any(a["skin_weights"] < -SKIN_WEIGHT_TOLERANCE) or np.abs(sums - 1).max() > SKIN_WEIGHT_TOLERANCE:
            self.problem(path, f"skin weights must be >= 0 and sum to 1 per vertex (sums range "
                               f"{sums.min():.4f}..{sums.max():.4f})")
        for key in ("bind_transforms", "rest_transforms", "local_transforms"):
            rotation = a[key][..., :3, :3].reshape(-1, 3, 3)
            error = np.abs(np.einsum("nji,njk->nik", rotation, rotation) - np.eye(3)).max(axis=(1, 2))
            bad = (error > 10 * ROTATION_TOLERANCE) | (np.linalg.det(rotation) <= 0)
            if bad.any():
                index = int(np.flatnonzero(bad)[0])
                self.problem(path, f"body rig {key!r}: rotation part is not orthonormal with det +1 "
                                   f"(entry {np.unravel_index(index, a[key].shape[:-2])}, "
                                   f"max |R^T R - I| = {error[index]:.2e})")
        if self.problems and any(p.file == self.rel(path) for p in self.problems):
            raise _Stop
        return BodyRig(
            rest_vertices=a["rest_vertices"].astype(np.float64), faces=a["faces"].astype(np.int64),
            uv=a["uv"].astype(np.float64), joint_names=a["joint_names"], parents=parents,
            bind_transforms=a["bind_transforms"].astype(np.float64),
            rest_transforms=a["rest_transforms"].astype(np.float64),
            skin_indices=a["skin_indices"].astype(np.int64), skin_weights=a["skin_weights"].astype(np.float64),
            local_transforms=a["local_transforms"].astype(np.float64),
        )

    def read_body_meshes(self, folder: Path):
        frames, faces, _ = self.read_mesh_sequence(folder, "body")
        return frames, faces

    def body_topology(self, rig: BodyRig | None, meshes, paths: dict) -> np.ndarray | None:
        if rig is not None and meshes is not None:
            if len(meshes[0][0]) != len(rig.rest_vertices) or not np.array_equal(meshes[1], rig.faces):
                self.problem(paths["body_meshes"], "body meshes and body rig have different topologies")
                return None
        if rig is not None:
            return rig.faces
        return meshes[1] if meshes is not None else None

    def read_attachment(self, path: Path, garment, body_faces: np.ndarray | None) -> Attachment:
        document = self.read_json(path, "garment attachment")
        if not self.schema_problems(path, document, "attachmentFile"):
            raise _Stop
        ids = np.array(document["vertex_ids"], np.int64)
        faces = np.array(document["body_faces"], np.int64)
        bary = np.array(document["barycentric"], np.float64)
        offset = np.array(document.get("normal_offset", np.zeros(len(ids))), np.float64)
        if offset.ndim == 1 and not (np.isfinite(offset).all() and np.abs(offset).max(initial=0.0) <= MAX_NORMAL_OFFSET_M):
            self.problem(path, f"normal_offset must be finite and within +-{MAX_NORMAL_OFFSET_M:g} m of the body surface "
                               f"(largest: {np.abs(offset).max():g} m)")
            raise _Stop
        if not (len(ids) == len(faces) == len(bary) == len(offset)):
            self.problem(path, f"vertex_ids, body_faces, barycentric and normal_offset must have the same "
                               f"length, got {len(ids)}, {len(faces)}, {len(bary)}, {len(offset)}")
            raise _Stop
        if garment is not None:
            num_vertices = garment[0].shape[1]
            out = (ids < 0) | (ids >= num_vertices)
            if out.any():
                self.problem(path, f"attachment vertex id {int(ids[out][0])} is out of range: the garment has "
                                   f"{num_vertices} vertices (0..{num_vertices - 1}); {int(out.sum())} ids are out of range")
        if len(np.unique(ids)) != len(ids):
            self.problem(path, "attachment vertex ids must be unique")
        if body_faces is not None:
            out = (faces < 0) | (faces >= len(body_faces))
            if out.any():
                self.problem(path, f"attachment body face {int(faces[out][0])} is out of range: the body has "
                                   f"{len(body_faces)} faces")
        if not (np.isfinite(bary).all() and np.isfinite(offset).all()):
            self.problem(path, "attachment barycentric coords / offsets must be finite")
        elif bary.min() < -BARYCENTRIC_TOLERANCE or np.abs(bary.sum(axis=1) - 1).max() > BARYCENTRIC_TOLERANCE:
            self.problem(path, "attachment barycentric coords must be >= 0 and sum to 1")
        return Attachment(ids, faces, bary, offset)

    def read_images(self, folder: Path, listed: list[str], cameras: dict[str, Camera] | None, what: str):
        if not folder.is_dir():
            self.problem(folder, f"missing {what} folder")
            raise _Stop
        for entry in sorted(folder.iterdir()):
            if entry.is_dir() and entry.name not in listed:
                self.problem(entry, f"{what}s for camera {entry.name!r}, which is referenced here but not "
                                    f"defined (not in capture.json 'cameras')")
        result = {}
        for name in listed:
            paths = [folder / name / frame_file_name(frame, ".png") for frame in self.frames]
            result[name] = paths
            for frame, path in zip(self.frames, paths):
                if not path.exists():
                    self.problem(path, f"missing frame {frame}: {what} for camera {name!r} not found")
                    continue
                try:
                    self.checked_inside(path, path, f"{what} file")
                    width, height = png_size(path, what)
                except _Stop:
                    continue
                except CaptureError as exc:
                    self.problem(path, exc.problem)
                    continue
                camera = (cameras or {}).get(name)
                if camera is not None and (width, height) != (camera.width, camera.height):
                    self.problem(path, f"{what} is {width}x{height} but camera {name!r} is "
                                       f"{camera.width}x{camera.height}")
        return result
