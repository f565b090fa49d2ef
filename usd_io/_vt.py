"""numpy -> Vt array conversion that is fast enough for bakes.

`Vt.Vec3fArray.FromNumpy` runs at well under 1 GB/s here (element-wise conversion), which
alone would cost most of the 1 s budget of a 300-frame, 20k-vertex bake. A freshly
allocated VtArray owns contiguous storage of exactly the Gf element layout, so we fill it
with one numpy copy through a writable view of that storage. This is only done on arrays
we just allocated and have not handed to USD yet (copy-on-write is not bypassed for data
USD already shares). If the view cannot be made, we fall back to FromNumpy.

Quaternions: numpy arrays in this package are (w, x, y, z) — the 3DGS .ply order and the
order Gf.Quatf's constructor takes. Gf stores the imaginary part first (x, y, z, w), so
`quatf_array` reorders.
"""
from __future__ import annotations

import ctypes

import numpy as np
from pxr import Gf, Vt

_SCALAR_CTYPES = {np.float32: ctypes.c_float, np.float64: ctypes.c_double, np.int32: ctypes.c_int32}


def _writable_view(vt_array, scalar_dtype, width: int) -> np.ndarray | None:
    count = len(vt_array)
    if count == 0:
        return None
    address = np.asarray(vt_array).__array_interface__["data"][0]
    buffer_type = _SCALAR_CTYPES[scalar_dtype] * (count * width)
    flat = np.ctypeslib.as_array(buffer_type.from_address(address))
    return flat.reshape(count, width) if width > 1 else flat


def _fill(vt_type, values: np.ndarray, scalar_dtype, width: int):
    values = np.ascontiguousarray(values, dtype=scalar_dtype)
    expected_shape = (values.shape[0], width) if width > 1 else (values.shape[0],)
    if values.shape != expected_shape:
        raise ValueError(f"expected an array of shape (N, {width}) for {vt_type.__name__}, got {values.shape}")
    result = vt_type(values.shape[0])
    view = _writable_view(result, scalar_dtype, width) if _FAST_PATH_OK else None
    if view is None:
        return vt_type.FromNumpy(values) if values.shape[0] else result
    view[...] = values
    return result


def vec3f_array(values) -> Vt.Vec3fArray:
    """(N, 3) -> Vt.Vec3fArray (also used for point3f[], normal3f[], vector3f[], color3f[])."""
    return _fill(Vt.Vec3fArray, np.asarray(values), np.float32, 3)


def vec2f_array(values) -> Vt.Vec2fArray:
    return _fill(Vt.Vec2fArray, np.asarray(values), np.float32, 2)


def float_array(values) -> Vt.FloatArray:
    return _fill(Vt.FloatArray, np.asarray(values).reshape(-1), np.float32, 1)


def int_array(values) -> Vt.IntArray:
    return _fill(Vt.IntArray, np.asarray(values).reshape(-1), np.int32, 1)


def quatf_array(wxyz) -> Vt.QuatfArray:
    """(N, 4) quaternions in (w, x, y, z) order -> Vt.QuatfArray (stored x, y, z, w)."""
    wxyz = np.asarray(wxyz, dtype=np.float32)
    if wxyz.ndim != 2 or wxyz.shape[1] != 4:
        raise ValueError(f"expected quaternions of shape (N, 4), got {wxyz.shape}")
    result = Vt.QuatfArray(wxyz.shape[0])
    view = _writable_view(result, np.float32, 4) if _FAST_PATH_OK else None
    if view is None:
        xyzw = np.ascontiguousarray(np.concatenate([wxyz[:, 1:4], wxyz[:, 0:1]], axis=1))
        return Vt.QuatfArray.FromNumpy(xyzw) if len(xyzw) else result
    # Reorder with one contiguous copy shifted by one float (puts every x, y, z in place)
    # and one strided copy of the w column; a (N, 3) strided copy is several times slower.
    wxyz = np.ascontiguousarray(wxyz)
    view.reshape(-1)[:-1] = wxyz.reshape(-1)[1:]
    view[:, 3] = wxyz[:, 0]
    return result


def quatf_to_numpy(quats) -> np.ndarray:
    """Vt.QuatfArray -> (N, 4) float32 in (w, x, y, z) order."""
    xyzw = np.asarray(quats, dtype=np.float32).reshape(-1, 4)
    return np.concatenate([xyzw[:, 3:4], xyzw[:, 0:3]], axis=1)


def matrix4d_array(column_vector_matrices) -> Vt.Matrix4dArray:
    """(N, 4, 4) numpy matrices in column-vector convention (x' = M @ x, translation in
    M[:3, 3]) -> Vt.Matrix4dArray in USD's row-vector convention (translation in row 3)."""
    usd_layout = np.ascontiguousarray(np.swapaxes(np.asarray(column_vector_matrices, dtype=np.float64), -1, -2))
    return Vt.Matrix4dArray.FromNumpy(usd_layout)


def matrix4d(column_vector_matrix) -> Gf.Matrix4d:
    return Gf.Matrix4d(np.asarray(column_vector_matrix, dtype=np.float64).T.tolist())


def matrices_to_numpy(vt_matrices) -> np.ndarray:
    """Vt.Matrix4dArray (row-vector) -> (N, 4, 4) float64 column-vector matrices."""
    return np.swapaxes(np.asarray(vt_matrices, dtype=np.float64).reshape(-1, 4, 4), -1, -2).copy()


def _check_fast_path() -> bool:
    # Prove once per process that the view writes where FromNumpy would (same layout).
    global _FAST_PATH_OK
    _FAST_PATH_OK = True
    try:
        sample = np.arange(12, dtype=np.float32).reshape(4, 3)
        ok = np.array_equal(np.asarray(_fill(Vt.Vec3fArray, sample, np.float32, 3)), sample)
        quat = _fill(Vt.QuatfArray, np.array([[1, 2, 3, 4]], np.float32), np.float32, 4)[0]
        ok = ok and quat.GetReal() == 4 and tuple(quat.GetImaginary()) == (1, 2, 3)
    except Exception:  # any failure means: use the slow, safe path
        ok = False
    _FAST_PATH_OK = ok
    return ok


_FAST_PATH_OK = False
_check_fast_path()
