"""Deterministic .npz files (not a stage): same arrays, same bytes.

numpy's savez stamps each zip member with the current time, so rewriting identical arrays
changes the file's digest, and with it every downstream stage key. Members here carry a fixed
timestamp, so an identical rerun publishes identical bytes.
"""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

FIXED_TIME = (1980, 1, 1, 0, 0, 0)


def save_npz(path: Path, arrays: dict, compressed: bool = False) -> None:
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", compression=method) as archive:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=FIXED_TIME)
            info.compress_type = method
            archive.writestr(info, buffer.getvalue())
