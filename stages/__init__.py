"""Pipeline stages: one module per stage. A new stage is a module here plus one line below.

Order matters only for display; the engine orders tasks by their dependencies.
"""

STAGE_MODULES: list[str] = [
    "stages.synth",
    "stages.ingest",
    "stages.rig",
    "stages.garment",
    "stages.fit_physics",
    "stages.asset",
    "stages.simulate",
    "stages.bake",
    "stages.eval_physics",
    "stages.fit_appearance",
    "stages.render",
    "stages.eval_appearance",
    "stages.stress",
    "stages.speed_error",
    "stages.peer",
    "stages.report",
]
