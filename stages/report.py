"""Stage `report`: every figure the build measured in one page (``index.html``) and ``report.json``.

All inputs are optional, so a project without some stage still reports what exists; every
other stage of the project is an (optional) input too, for the per-stage wall-time table.
The builder is :mod:`stages.report_html`; formats in docs/report.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.stage import Stage, StageOutput, register

REPORT_INPUTS = ("eval_physics", "eval_appearance", "stress", "speed_error", "peer", "fit_physics",
                 "fit_appearance", "render", "simulate", "bake", "ingest")


@dataclass(frozen=True)
class ReportParams:
    title: str = field(default="", metadata={"help": "page title (default: 'avatarbake report — <project name>')"})


@register
class Report(Stage):
    name = "report"
    version = 1
    Params = ReportParams
    outputs = ("index.html", "report.json")
    description = "report/index.html + report.json: accuracy, stability, speed vs error, peer, build times"

    @classmethod
    def needs(cls, params, project):
        needs = {name: StageOutput(name, optional=True) for name in REPORT_INPUTS}
        for name in getattr(project, "stages", {}):
            if name != cls.name and name not in needs:
                needs[name] = StageOutput(name, optional=True)
        return needs

    def run(self, ctx):
        from stages.report_html import build_report

        title = ctx.params.title or f"avatarbake report — {ctx.project_dir.name}"
        report = build_report(ctx.inputs, ctx.out, title=title)
        ctx.record(index=str(ctx.publish_dir / "index.html"), missing=",".join(report["missing"]) or None)
