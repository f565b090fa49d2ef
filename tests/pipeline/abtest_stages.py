"""Test-only stages: a 12-task DAG that exercises the engine without USD or Warp.

source -> double -> square ---------> combine -> summary
      \\-> shift  -> (per motion) scale[m] -> total
slow (sleeps, writes a partial file first) and flaky (fails on demand) hang off source.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

from pipeline.stage import ProjectPath, Stage, StageError, StageOutput, register


def _read(path):
    return json.loads((path / "value.json").read_text())["value"]


def _write(ctx, value):
    (ctx.out / "value.json").write_text(json.dumps({"value": value}))
    ctx.progress(1, 1, "written")


@dataclass(frozen=True)
class SourceParams:
    path: str = "data.txt"


@register
class Source(Stage):
    name = "source"
    Params = SourceParams
    outputs = ("value.json",)

    @classmethod
    def needs(cls, params, project):
        return {"data": ProjectPath(params.path)}

    def run(self, ctx):
        text = ctx.input("data").read_text()
        _write(ctx, sum(int(x) for x in text.split()))


def _unary(name_, fn, upstream="source", version_=1, extra=None):
    @dataclass(frozen=True)
    class P:
        offset: int = 0

    class S(Stage):
        name = name_
        version = version_
        Params = P
        outputs = ("value.json",)

        @classmethod
        def needs(cls, params, project):
            return {"x": StageOutput(upstream)}

        def run(self, ctx):
            _write(ctx, fn(_read(ctx.input("x"))) + ctx.params.offset)

    S.__name__ = S.__qualname__ = f"Stage_{name_}"
    return register(S)


_unary("double", lambda v: 2 * v)
_unary("square", lambda v: v * v, upstream="double")
_unary("shift", lambda v: v + 1)
_unary("negate", lambda v: -v, upstream="shift")
_unary("half", lambda v: v // 2, upstream="negate")


@dataclass(frozen=True)
class ScaleParams:
    factor: float = 2.0


@register
class Scale(Stage):
    name = "scale"
    fan_out = "motion"
    Params = ScaleParams
    outputs = ("value.json",)

    @classmethod
    def needs(cls, params, project, motion=None):
        return {"x": StageOutput("shift")}

    def run(self, ctx):
        weight = float(ctx.motion.get("source", "1") or 1)
        _write(ctx, _read(ctx.input("x")) * ctx.params.factor * weight)


@register
class Total(Stage):
    name = "total"
    outputs = ("value.json",)

    @classmethod
    def needs(cls, params, project):
        return {"scaled": StageOutput("scale")}

    def run(self, ctx):
        _write(ctx, sum(_read(p) for n, p in ctx.inputs.items()))


@register
class Combine(Stage):
    name = "combine"
    outputs = ("value.json",)

    @classmethod
    def needs(cls, params, project):
        return {"a": StageOutput("square"), "b": StageOutput("half"), "t": StageOutput("total")}

    def run(self, ctx):
        _write(ctx, _read(ctx.input("a")) + _read(ctx.input("b")) + _read(ctx.input("t")))


@register
class Summary(Stage):
    name = "summary"
    outputs = ("summary.txt",)

    @classmethod
    def needs(cls, params, project):
        return {"c": StageOutput("combine")}

    def run(self, ctx):
        (ctx.out / "summary.txt").write_text(f"total={_read(ctx.input('c'))}\n")


@dataclass(frozen=True)
class SlowParams:
    seconds: float = 0.0


@register
class Slow(Stage):
    name = "slow"
    Params = SlowParams
    outputs = ("value.json", "partial.bin")

    @classmethod
    def needs(cls, params, project):
        return {"x": StageOutput("source")}

    def run(self, ctx):
        (ctx.out / "partial.bin").write_bytes(b"x" * 1024)
        marker = os.environ.get("ABTEST_STARTED")
        if marker:
            with open(marker, "a") as fh:
                fh.write(f"{os.getpid()}\n")
        steps = max(1, int(ctx.params.seconds * 10))
        for i in range(steps):
            time.sleep(ctx.params.seconds / steps)
            ctx.progress(i + 1, steps, "sleeping")
        _write(ctx, _read(ctx.input("x")))


@dataclass(frozen=True)
class FlakyParams:
    fail: bool = False


@register
class Flaky(Stage):
    name = "flaky"
    Params = FlakyParams
    outputs = ("value.json",)

    @classmethod
    def needs(cls, params, project):
        return {"x": StageOutput("source")}

    def run(self, ctx):
        if ctx.params.fail:
            (ctx.out / "value.json").write_text("half-writ")
            raise StageError("flaky was told to fail")
        _write(ctx, 1)


@register
class AfterFlaky(Stage):
    name = "after_flaky"
    outputs = ("value.json",)

    @classmethod
    def needs(cls, params, project):
        return {"x": StageOutput("flaky")}

    def run(self, ctx):
        _write(ctx, _read(ctx.input("x")) + 1)
