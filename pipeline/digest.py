"""Content digests of files and folders, with a stat cache so a no-op build reads nothing.

A file is re-hashed only when its (size, mtime, inode) changed; touching a file therefore costs
one read and, since the digest is unchanged, triggers no rebuild.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

CHUNK = 1 << 20


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def combine(items: dict[str, str]) -> str:
    """One digest for a mapping of names to digests, independent of insertion order."""
    h = hashlib.sha256()
    for name in sorted(items):
        h.update(name.encode())
        h.update(b"\0")
        h.update(items[name].encode())
        h.update(b"\n")
    return h.hexdigest()


def canonical_json(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


class StatCache:
    def __init__(self, path: Path | None):
        self.path = path
        self.entries: dict[str, list] = {}
        self.dirty = False
        if path is not None and path.is_file():
            try:
                self.entries = json.loads(path.read_text())
            except (OSError, ValueError):
                self.entries = {}

    def digest(self, path: Path) -> str:
        st = path.stat()
        key = str(path.resolve())
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        entry = self.entries.get(key)
        if entry is not None and entry[:3] == stamp:
            return entry[3]
        digest = file_digest(path)
        self.entries[key] = stamp + [digest]
        self.dirty = True
        return digest

    def tree(self, root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
        """Relative path -> digest for every file under ``root`` (or ``root`` itself)."""
        root = Path(root)
        if root.is_file():
            return {root.name: self.digest(root)}
        digests = {}
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            dirnames.sort()
            for name in sorted(filenames):
                full = Path(dirpath) / name
                rel = full.relative_to(root).as_posix()
                if rel in skip:
                    continue
                digests[rel] = self.digest(full)
        return digests

    def forget(self, root: Path) -> None:
        prefix = str(Path(root).resolve())
        for key in [k for k in self.entries if k == prefix or k.startswith(prefix + os.sep)]:
            del self.entries[key]
        self.dirty = True

    def save(self) -> None:
        if not self.dirty or self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(self.entries))
        os.replace(tmp, self.path)
        self.dirty = False
