"""The content-addressed store and atomic publishing of stage outputs.

Layout under a project's ``out`` folder::

    <stage>/ or <stage>/<motion>/       published outputs (what users and DCCs open)
    .avatarbake/store/<task>/<key>/     one entry per stage key (its own copy of the files)

A stage writes into a temporary sibling of its publish folder (same depth, so relative paths
between published folders, e.g. USD references, resolve while it runs), then the engine

1. records digests and provenance in ``avatarbake.provenance.json``,
2. copies the files into the store under the stage key (write to a temp name, rename),
3. swaps the temporary folder into place with renames.

A crash at any point leaves either the old output, no output, or the new one; never a mix.
Nothing outside ``out`` is ever written: every path is checked to stay inside it.

Published files and store entries never share storage (no hard links): an edit of a published
file must not reach the cache, and damage to one copy must leave the other to restore from.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
from pathlib import Path

from pipeline.digest import StatCache, combine, file_digest

PROVENANCE = "avatarbake.provenance.json"
TMP_MARK = ".tmp-"


class StoreError(Exception):
    pass


def _inside(root: Path, path: Path) -> Path:
    root = root.resolve()
    resolved = path.resolve()
    if resolved != root and root not in resolved.parents:
        raise StoreError(f"refusing to write {path}: outside the build folder {root}")
    return path


def task_slug(task: str) -> str:
    """``bake[walk]`` -> ``bake.walk`` (store folder names)."""
    return task.replace("[", ".").replace("]", "")


def publish_dir(out: Path, stage: str, motion: str | None) -> Path:
    path = out / stage if motion is None else out / stage / motion
    return _inside(out, path)


def make_tmp_dir(target: Path) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}{TMP_MARK}{os.getpid()}-{secrets.token_hex(4)}"
    tmp.mkdir()
    return tmp


def read_manifest(folder: Path) -> dict | None:
    try:
        return json.loads((folder / PROVENANCE).read_text())
    except (OSError, ValueError):
        return None


def output_digests(folder: Path, stat_cache: StatCache) -> dict[str, str]:
    return stat_cache.tree(folder, skip=(PROVENANCE,))


def changed_outputs(folder: Path, manifest: dict, stat_cache: StatCache | None) -> tuple[list[str], list[str]]:
    """(missing, changed): recorded outputs absent from ``folder``, and present ones whose
    content no longer has the recorded digest. ``stat_cache`` None hashes every file (what
    `verify` and a restore do); with one, a file whose size, mtime and inode are unchanged is
    trusted."""
    missing, changed = [], []
    for rel, digest in manifest.get("outputs", {}).items():
        path = folder / rel
        if not path.is_file():
            missing.append(rel)
        elif (file_digest(path) if stat_cache is None else stat_cache.digest(path)) != digest:
            changed.append(rel)
    return missing, changed


def check_outputs(folder: Path, manifest: dict, stat_cache: StatCache | None) -> str | None:
    """None when every recorded output is present with its recorded digest, else why not."""
    missing, changed = changed_outputs(folder, manifest, stat_cache)
    if missing:
        return f"output missing: {missing[0]}"
    if changed:
        return f"output changed: {changed[0]} (digest differs from the one recorded)"
    return None


def _copy_tree(src: Path, dst: Path) -> None:
    for dirpath, _dirnames, filenames in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for name in filenames:
            shutil.copy2(Path(dirpath) / name, dst / rel / name)


def _remove(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)


def _swap_into_place(tmp: Path, target: Path, trash_dir: Path) -> None:
    trash_dir.mkdir(parents=True, exist_ok=True)
    old = None
    if target.exists() or target.is_symlink():
        old = trash_dir / f"{target.name}-{secrets.token_hex(4)}"
        os.rename(target, old)
    os.rename(tmp, target)
    if old is not None:
        _remove(old)


class Store:
    def __init__(self, out: Path, stat_cache: StatCache):
        self.out = out
        self.root = out / ".avatarbake" / "store"
        self.trash = out / ".avatarbake" / "trash"
        self.stat_cache = stat_cache

    def entry(self, task: str, key: str) -> Path:
        return _inside(self.out, self.root / task_slug(task) / key)

    def cached(self, task: str, key: str) -> Path | None:
        """A store entry for this key whose files still have their recorded digests, checked by
        content (a flipped byte keeps size and mtime)."""
        entry = self.entry(task, key)
        manifest = read_manifest(entry)
        if manifest is None or manifest.get("key") != key:
            return None
        if check_outputs(entry, manifest, None) is not None:
            return None
        return entry

    def publish(self, tmp: Path, target: Path, manifest: dict) -> dict:
        """Record digests, store under the key, move into place. Returns the manifest."""
        _inside(self.out, tmp)
        _inside(self.out, target)
        outputs = output_digests(tmp, self.stat_cache)
        manifest = dict(manifest, outputs=outputs, output_digest=combine(outputs))
        (tmp / PROVENANCE).write_text(json.dumps(manifest, indent=2, sort_keys=True))
        entry = self.entry(manifest["task"], manifest["key"])
        if self.cached(manifest["task"], manifest["key"]) is None:
            staging = make_tmp_dir(entry)
            _copy_tree(tmp, staging)
            _swap_into_place(staging, entry, self.trash)
        _swap_into_place(tmp, target, self.trash)
        self.stat_cache.forget(target)
        return manifest

    def restore(self, task: str, key: str, target: Path) -> dict:
        entry = self.cached(task, key)
        if entry is None:
            raise StoreError(f"{task}: no intact cache entry for key {key[:12]}")
        tmp = make_tmp_dir(target)
        _copy_tree(entry, tmp)
        _swap_into_place(tmp, target, self.trash)
        self.stat_cache.forget(target)
        return read_manifest(target)

    def prune(self, keep: dict[str, str]) -> int:
        """Delete store entries other than the ones named in ``keep`` (task slug -> key)."""
        removed = 0
        if not self.root.is_dir():
            return 0
        for task_dir in self.root.iterdir():
            for entry in task_dir.iterdir():
                if keep.get(task_dir.name) != entry.name:
                    _remove(entry)
                    removed += 1
        return removed

    def clean_stale(self) -> list[Path]:
        """Remove temporary folders left by an interrupted build (caller holds the lock)."""
        stale = []
        for pattern in ("*", "*/*", ".avatarbake/store/*/*"):
            for path in self.out.glob(pattern):
                if path.name.startswith(".") and TMP_MARK in path.name and path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                    stale.append(path)
        if self.trash.exists():
            shutil.rmtree(self.trash, ignore_errors=True)
        return stale
