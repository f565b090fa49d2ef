"""The stage API: what a stage declares, and what it gets when it runs.

A stage is a subclass of :class:`Stage` registered with :func:`register`. It declares

* ``name`` and ``version`` (bump the version when the stage's code changes its output),
* ``Params``: a dataclass of typed parameters with defaults, read from the project file's
  table of the same name (or ``config_table``),
* ``needs(params, project)``: its inputs, as :class:`StageOutput` (another stage's published
  folder) or :class:`ProjectPath` (a file or folder inside the project),
* ``outputs``: the file names it must produce in its output folder,
* ``run(ctx)``: the work. ``ctx.out`` is a private temporary folder; the engine publishes it
  atomically when ``run`` returns.

Stage modules keep heavy imports (pxr, warp) inside ``run`` so that planning a build, which
imports every stage module, stays fast.
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar

_REGISTRY: dict[str, type["Stage"]] = {}


class StageError(Exception):
    """A stage failed for a reason it can state (bad input, unstable simulation...)."""


class InputError(StageError):
    """The stage's input or settings are wrong (a capture file, a parameter the scene cannot
    take): the message names the file or setting and the problem; the build exits 2, as for a
    bad project file, and shows no traceback. Libraries below the pipeline (the solver) mark
    their own such errors with a class attribute ``bad_input = True`` instead."""


def is_input_error(exc: BaseException) -> bool:
    return isinstance(exc, InputError) or bool(getattr(exc, "bad_input", False))


@dataclass(frozen=True)
class StageOutput:
    """The published output folder of another stage.

    ``same_motion`` links a fan-out stage to the upstream task of the same motion
    (``bake[walk]`` needs ``simulate[walk]``).
    """

    stage: str
    same_motion: bool = False
    optional: bool = False


@dataclass(frozen=True)
class ProjectPath:
    """A file or folder whose content is an input: relative to the project's inputs folder
    (``[project] inputs``), or with ``own=True`` to the project file's own folder (files that
    belong to this project alone, such as its USD overrides). ``optional``: absent is no input
    (creating it later is a change like any other)."""

    path: str
    optional: bool = False
    own: bool = False


Input = StageOutput | ProjectPath


@dataclass(frozen=True)
class NoParams:
    pass


class Stage:
    name: ClassVar[str]
    version: ClassVar[int] = 1
    Params: ClassVar[type] = NoParams
    # Config table the params are read from; defaults to the stage name.
    config_table: ClassVar[str | None] = None
    # "motion": one task per [[motion]] entry, named ``name[motion]``.
    fan_out: ClassVar[str | None] = None
    outputs: ClassVar[tuple[str, ...]] = ()
    description: ClassVar[str] = ""

    @classmethod
    def table(cls) -> str:
        return cls.config_table or cls.name

    @classmethod
    def enabled(cls, project: Any) -> bool:
        """Whether this stage is part of the project's DAG (e.g. synth only with [synth])."""
        return True

    @classmethod
    def needs(cls, params: Any, project: Any, motion: dict | None = None) -> dict[str, Input]:
        """Inputs by name. Fan-out stages are called once per motion with its [[motion]] entry."""
        return {}

    def run(self, ctx: "Context") -> None:  # pragma: no cover - abstract
        raise NotImplementedError


def register(stage_cls: type[Stage]) -> type[Stage]:
    if not dataclasses.is_dataclass(stage_cls.Params):
        raise TypeError(f"stage {stage_cls.__name__}: Params must be a dataclass")
    name = stage_cls.name
    existing = _REGISTRY.get(name)
    if existing is not None and existing.__qualname__ != stage_cls.__qualname__:
        raise ValueError(f"two stages are registered as {name!r}: {existing} and {stage_cls}")
    _REGISTRY[name] = stage_cls
    return stage_cls


def registry() -> dict[str, type[Stage]]:
    return dict(_REGISTRY)


def clear_registry() -> None:
    _REGISTRY.clear()


@dataclass
class Context:
    """What a running stage sees. Created by the engine in the worker process."""

    task: str
    stage: str
    motion: dict | None
    params: Any
    inputs: dict[str, Path]
    out: Path
    publish_dir: Path
    project_dir: Path
    provenance: dict
    progress_cb: Callable[[int, int, str], None] | None = None
    info: dict = field(default_factory=dict)

    def input(self, name: str) -> Path:
        try:
            return self.inputs[name]
        except KeyError:
            raise StageError(f"{self.task}: no input named {name!r} "
                             f"(has: {', '.join(sorted(self.inputs)) or 'none'})") from None

    def relpath_from_publish(self, target: Path) -> str:
        """Path of ``target`` relative to where this stage's output will be published.

        USD layers reference each other with relative paths so an output folder can be moved
        as a whole; they must be relative to the final location, not the temporary one.
        """
        import os

        return os.path.relpath(Path(target).resolve(), self.publish_dir.resolve()).replace(os.sep, "/")

    def progress(self, done: int, total: int, label: str = "") -> None:
        if self.progress_cb is not None:
            self.progress_cb(done, total, label)

    def record(self, **values: Any) -> None:
        """Values (device, counts...) copied into the build log and the provenance file."""
        self.info.update(values)


# ---- typed parameters -------------------------------------------------------------------


def _type_ok(value: Any, annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    if annotation is Any:
        return True
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_type_ok(value, a) for a in typing.get_args(annotation))
    if annotation is type(None):
        return value is None
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if annotation is str:
        return isinstance(value, str)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            return False
        args = typing.get_args(annotation)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_type_ok(v, a) for v, a in zip(value, args))
        inner = args[0] if args else Any
        return all(_type_ok(v, inner) for v in value)
    if origin is dict:
        return isinstance(value, dict)
    return isinstance(value, annotation)


def _coerce(value: Any, annotation: Any) -> Any:
    """Normalise TOML values to the declared type (ints given for floats, lists for tuples)."""
    if annotation is float and isinstance(value, int):
        return float(value)
    origin = typing.get_origin(annotation)
    if origin in (list, tuple) and isinstance(value, (list, tuple)):
        args = typing.get_args(annotation)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return tuple(_coerce(v, a) for v, a in zip(value, args))
        inner = args[0] if args else Any
        return origin(_coerce(v, inner) for v in value)
    return value


def type_name(annotation: Any) -> str:
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def make_params(params_cls: type, values: dict, where: Callable[[str], str]) -> Any:
    """Build a Params instance, rejecting unknown keys and wrong types.

    ``where(key)`` returns "file:line" for error messages.
    """
    from pipeline.config import ConfigError

    hints = typing.get_type_hints(params_cls)
    fields = {f.name: f for f in dataclasses.fields(params_cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            known = ", ".join(sorted(fields)) or "none"
            raise ConfigError(f"{where(key)}: unknown key {key!r} (known keys: {known})")
        annotation = hints[key]
        if not _type_ok(value, annotation):
            raise ConfigError(f"{where(key)}: {key!r} must be {type_name(annotation)}, "
                              f"got {type(value).__name__} {value!r}")
        if not _all_finite(value):
            raise ConfigError(f"{where(key)}: {key!r} must be a finite number, got {value!r}")
        choices = fields[key].metadata.get("choices")
        if choices is not None and value not in choices:
            raise ConfigError(f"{where(key)}: {key!r} must be one of {list(choices)}, got {value!r}")
        check = fields[key].metadata.get("check")
        if check is not None:
            problem = check(value)
            if problem:
                raise ConfigError(f"{where(key)}: {key!r} {problem}")
        kwargs[key] = _coerce(value, annotation)
    return params_cls(**kwargs)


def _all_finite(value: Any) -> bool:
    """TOML has inf and nan; no stage parameter means either (and inf passes a `> 0` check)."""
    import math

    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(_all_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    return True


def params_to_dict(params: Any) -> dict:
    return dataclasses.asdict(params)


def positive(value: Any) -> str | None:
    return None if value > 0 else "must be > 0"
