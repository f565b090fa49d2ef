"""A self-contained hand-off folder: entry layers (asset.usda, shots) with every layer, clip and
asset they compose, copied under one folder with every asset path rewritten relative and inside
it, and the GarmentPhysicsAPI schema plugin beside them.

    package_layers([out / "asset/asset.usda", out / "bake/walk/shot.usda"], root=out, dest=folder)

A dependency under ``root`` keeps its path relative to ``root`` (asset/asset.usda,
fit_physics/physics.usda, bake/walk/clips/...); one outside it (a project's overrides layer)
goes under ``external/<its folder>/<its name>``. `write_package` does it into a temporary
sibling, validates it and renames it into place.
"""
from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path

from pxr import Sdf, UsdUtils

from ._layers import relative_asset_path

PLUGIN_FOLDER = "plugin"
PLUGIN_FILES = ("plugInfo.json", "generatedSchema.usda", "schema.usda", "README.md")


class PackageError(RuntimeError):
    pass


def _dependencies(entry: Path) -> list[Path]:
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(entry)))
    if unresolved:
        raise PackageError(f"{entry}: cannot resolve {', '.join(sorted(unresolved)[:5])}")
    files = [Path(layer.realPath) for layer in layers if layer.realPath] + [Path(a) for a in assets]
    return [f.resolve() for f in files]


def _destination(source: Path, root: Path, dest: Path) -> Path:
    if source.is_relative_to(root):
        return dest / source.relative_to(root)
    return dest / "external" / source.parent.name / source.name


def package_layers(entries: list[Path], root: Path, dest: Path) -> dict[Path, Path]:
    """Copy ``entries`` and their dependencies into ``dest`` (which must not exist). Returns
    source -> copy for every file copied."""
    from schemas import SCHEMAS_DIR

    root = Path(root).resolve()
    mapping: dict[Path, Path] = {}
    for entry in entries:
        for source in [Path(entry).resolve()] + _dependencies(Path(entry)):
            mapping.setdefault(source, _destination(source, root, dest))
    dest.mkdir(parents=True)
    for source, copy in mapping.items():
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, copy)
    for source, copy in mapping.items():
        layer = Sdf.Layer.FindOrOpen(str(copy)) if Sdf.FileFormat.FindByExtension(copy.suffix.lstrip(".")) else None
        if layer is None:
            continue

        def moved(asset_path: str, source=source, copy=copy) -> str:
            if not asset_path or "://" in asset_path:
                return asset_path
            target = (source.parent / asset_path).resolve() if not os.path.isabs(asset_path) else Path(asset_path)
            return relative_asset_path(copy, mapping[target]) if target in mapping else asset_path

        UsdUtils.ModifyAssetPaths(layer, moved)
        layer.Save()
    plugin = dest / PLUGIN_FOLDER
    plugin.mkdir()
    for name in PLUGIN_FILES:
        shutil.copy2(SCHEMAS_DIR / name, plugin / name)
    return mapping


def outside_paths(entry: Path, folder: Path) -> list[str]:
    """Every dependency of ``entry`` that resolves outside ``folder`` (none for a package)."""
    folder = Path(folder).resolve()
    return sorted(str(p) for p in _dependencies(entry) if not p.is_relative_to(folder))


def write_package(entries: list[Path], root: Path, dest: Path, usdz: bool = False, title: str = "avatarbake package") -> int:
    """Package ``entries`` (layers under ``root``) into ``dest``, replacing it: written into a
    temporary sibling, with a .usdz per entry if asked, validated (every entry free of errors
    and of dependencies outside the folder), then renamed into place. Returns the files copied.
    Raises PackageError, leaving ``dest`` as it was."""
    from .validation import validation_errors

    dest = Path(dest)
    tmp = dest.parent / f".{dest.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        copied = package_layers(entries, root, tmp)
        packaged = [tmp / Path(e).resolve().relative_to(Path(root).resolve()) for e in entries]
        if usdz:
            for entry in packaged:
                target = tmp / f"{entry.parent.name if entry.stem == 'shot' else entry.stem}.usdz"
                if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(entry)), str(target)):
                    raise PackageError(f"{entry}: USD could not write {target.name}")
        problems = []
        for entry in packaged:
            problems += [f"{entry.relative_to(tmp)}: {e}" for e in validation_errors(entry)]
            problems += [f"{entry.relative_to(tmp)}: depends on {p}, outside the package" for p in outside_paths(entry, tmp)]
        if problems:
            raise PackageError("the package does not validate:\n  " + "\n  ".join(problems[:20]))
        (tmp / "README.txt").write_text(
            f"{title}\n\nEntry points: {', '.join(str(p.relative_to(tmp)) for p in packaged)}\n"
            f"Every path inside is relative: move or copy the folder as a whole.\n"
            f"Schema plugin (GarmentPhysicsAPI): add this folder's {PLUGIN_FOLDER}/ to PXR_PLUGINPATH_NAME.\n")
        if dest.exists():
            aside = dest.parent / f".{dest.name}.old-{secrets.token_hex(4)}"
            os.rename(dest, aside)
            os.rename(tmp, dest)
            shutil.rmtree(aside)
        else:
            os.rename(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return len(copied)
