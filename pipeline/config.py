"""Project files (``avatarbake.toml``): loading, validation and safe path resolution.

Configuration is data: it is parsed with ``tomllib`` and checked against the registered
stages' parameter dataclasses; nothing in it is evaluated or imported.
"""
from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.stage import Stage, make_params, registry

MOTION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")
PROJECT_KEYS = {"name", "out", "description", "inputs", "out_outside_project"}
# Folders a build must never write into (an `out` typo such as "/usr/lib"), even when
# [project] out_outside_project allows folders outside the project.
SYSTEM_FOLDERS = tuple(Path(p) for p in ("/", "/bin", "/boot", "/dev", "/etc", "/lib", "/lib64", "/proc", "/sbin",
                                          "/sys", "/usr"))
MOTION_KEYS = {"name", "source", "description"}


class ConfigError(Exception):
    """Bad project file: the message names the file, the line and the key."""


class PathEscapeError(ConfigError):
    """A configured path leaves the folder it must stay in."""


def resolve_inside(base: Path, relative: str, what: str) -> Path:
    """Resolve ``relative`` against ``base`` and refuse anything that ends up outside ``base``.

    Symlinks are resolved first, so a link inside the folder pointing outside is refused too.
    """
    base = Path(base).resolve()
    if Path(relative).is_absolute():
        raise PathEscapeError(f"{what}: absolute path {relative!r} is not allowed; "
                              f"give a path relative to {base}")
    candidate = (base / relative).resolve()
    if candidate != base and base not in candidate.parents:
        raise PathEscapeError(f"{what}: path {relative!r} resolves to {candidate}, outside {base}")
    return candidate


def check_tree_inside(root: Path, base: Path, what: str) -> None:
    """Refuse symlinks under ``root`` that point outside ``base``."""
    base = Path(base).resolve()
    root = Path(root)
    if not root.is_dir():
        return
    for path in root.rglob("*"):
        if path.is_symlink():
            target = path.resolve()
            if target != base and base not in target.parents:
                raise PathEscapeError(f"{what}: {path} is a symlink to {target}, outside {base}")


class _LineFinder:
    """Finds the line of a key in a TOML file, for error messages (tomllib keeps no lines)."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.lines = text.splitlines()

    def __call__(self, table: str | None, key: str | None = None, index: int | None = None) -> str:
        start, seen = 0, -1
        if table is not None:
            header = re.compile(r"^\s*\[\[?\s*" + re.escape(table) + r"\s*\]\]?\s*(#.*)?$")
            start = None
            for i, line in enumerate(self.lines):
                if header.match(line):
                    seen += 1
                    if index is None or seen == index:
                        start = i
                        break
            if start is None:
                return f"{self.path}"
        if key is None:
            return f"{self.path}:{start + 1}"
        pattern = re.compile(r"^\s*" + re.escape(key) + r"\s*=")
        for i in range(start + (1 if table else 0), len(self.lines)):
            if table is not None and i > start and re.match(r"^\s*\[", self.lines[i]):
                break
            if pattern.match(self.lines[i]):
                return f"{self.path}:{i + 1}"
        return f"{self.path}:{start + 1}"


@dataclass
class Project:
    file: Path
    dir: Path                    # where input paths resolve: the project file's folder or [project] inputs
    out: Path
    name: str
    raw: dict
    motions: list[dict]
    params: dict[str, Any] = field(default_factory=dict)   # stage name -> Params instance
    stages: dict[str, type[Stage]] = field(default_factory=dict)

    @property
    def state_dir(self) -> Path:
        return self.out / ".avatarbake"

    @property
    def own_dir(self) -> Path:
        """The project file's folder: where files that belong to this project alone live."""
        return self.file.parent

    def has_table(self, table: str) -> bool:
        return table in self.raw

    def path(self, relative: str, what: str) -> Path:
        return resolve_inside(self.dir, relative, what)


def load_project(file: Path | str, stages: dict[str, type[Stage]] | None = None) -> Project:
    file = Path(file)
    if file.is_dir():
        file = file / "avatarbake.toml"
    if not file.is_file():
        raise ConfigError(f"{file}: project file not found (create an avatarbake.toml or pass -p)")
    try:
        text = file.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{file}: not UTF-8 text (TOML files are UTF-8): byte {exc.start} is "
                          f"{exc.object[exc.start:exc.start + 1]!r}") from None
    except OSError as exc:
        raise ConfigError(f"{file}: cannot read the project file: {exc.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ConfigError(f"{file}: not valid TOML: {exc}") from None
    where = _LineFinder(file, text)
    stages = registry() if stages is None else stages

    project_table = raw.get("project", {})
    if not isinstance(project_table, dict):
        raise ConfigError(f"{where('project')}: [project] must be a table")
    for key in project_table:
        if key not in PROJECT_KEYS:
            raise ConfigError(f"{where('project', key)}: unknown key {key!r} in [project] "
                              f"(known keys: {', '.join(sorted(PROJECT_KEYS))})")
    project_dir = file.resolve().parent
    # `inputs` names the folder the project's input paths resolve in (and may not leave):
    # another project's folder, so one capture serves several projects (demo and production
    # settings). Default: the project file's own folder.
    inputs_value = project_table.get("inputs", ".")
    if not isinstance(inputs_value, str) or not inputs_value:
        raise ConfigError(f"{where('project', 'inputs')}: 'inputs' must be a non-empty string (a folder)")
    inputs_dir = (project_dir / inputs_value).resolve()
    if not inputs_dir.is_dir():
        raise ConfigError(f"{where('project', 'inputs')}: 'inputs' ({inputs_dir}) is not a folder")
    out_value = project_table.get("out", "out")
    if not isinstance(out_value, str) or not out_value:
        raise ConfigError(f"{where('project', 'out')}: 'out' must be a non-empty string")
    # Builds write and replace folders inside `out`: it stays inside the project's folder unless
    # [project] out_outside_project says otherwise, and is never a system folder, the project
    # folder itself or one of its parents.
    out = (project_dir / out_value).resolve()
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{where('project', 'out')}: 'out' ({out}) is a file; it must name a folder "
                          f"(created by the first build)")
    if out == project_dir or out in project_dir.parents:
        raise ConfigError(f"{where('project', 'out')}: 'out' ({out}) must not be the project "
                          f"folder or one of its parents")
    allow_outside = project_table.get("out_outside_project", False)
    if not isinstance(allow_outside, bool):
        raise ConfigError(f"{where('project', 'out_outside_project')}: 'out_outside_project' must be true or false")
    if out in SYSTEM_FOLDERS or any(out.is_relative_to(f) for f in SYSTEM_FOLDERS if f != Path("/")) \
            or out == Path.home().resolve():
        raise ConfigError(f"{where('project', 'out')}: 'out' ({out}) is a system or home folder; builds write "
                          f"and replace folders inside 'out': give it a folder of its own")
    if not allow_outside and not out.is_relative_to(project_dir):
        raise ConfigError(f"{where('project', 'out')}: 'out' ({out}) lies outside the project's folder "
                          f"{project_dir}; builds write and replace folders there. Set [project] "
                          f"out_outside_project = true to build there on purpose (a render volume, say)")
    if inputs_dir != project_dir and (out == inputs_dir or out in inputs_dir.parents or inputs_dir in out.parents):
        raise ConfigError(f"{where('project', 'out')}: 'out' ({out}) must not be the inputs folder "
                          f"({inputs_dir}), one of its parents or inside it")

    motions = []
    motion_list = raw.get("motion", [])
    if not isinstance(motion_list, list):
        raise ConfigError(f"{where('motion')}: motions are written as [[motion]] tables")
    names = set()
    for i, motion in enumerate(motion_list):
        for key in motion:
            if key not in MOTION_KEYS:
                raise ConfigError(f"{where('motion', key, i)}: unknown key {key!r} in [[motion]] "
                                  f"(known keys: {', '.join(sorted(MOTION_KEYS))})")
        name = motion.get("name")
        if not isinstance(name, str) or not MOTION_NAME.match(name):
            raise ConfigError(f"{where('motion', 'name', i)}: motion name must be letters, digits, "
                              f"'_' or '-' (got {name!r})")
        if name in names:
            raise ConfigError(f"{where('motion', 'name', i)}: motion {name!r} is defined twice")
        names.add(name)
        if not isinstance(motion.get("source", ""), str):
            raise ConfigError(f"{where('motion', 'source', i)}: 'source' must be a string")
        motions.append(dict(motion))

    known_tables = {"project", "motion"} | {cls.table() for cls in stages.values()}
    for table in raw:
        if table not in known_tables:
            raise ConfigError(f"{where(table)}: unknown table [{table}] (known: "
                              f"{', '.join(sorted(known_tables))})")

    project = Project(file=file.resolve(), dir=inputs_dir, out=out,
                      name=str(project_table.get("name", project_dir.name)), raw=raw,
                      motions=motions)
    for name, cls in stages.items():
        table = cls.table()
        values = raw.get(table, {})
        if not isinstance(values, dict):
            raise ConfigError(f"{where(table)}: [{table}] must be a table")
        project.params[name] = make_params(cls.Params, values,
                                           lambda key, t=table: where(t, key))
    project.stages = {n: c for n, c in stages.items() if c.enabled(project)}
    return project
