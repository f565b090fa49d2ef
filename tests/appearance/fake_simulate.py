"""A stand-in `simulate[motion]` for the appearance tests: publishes garment.npz with the
capture's tracked garment and posed body of the motion's clip (no physics)."""
from __future__ import annotations

from pipeline.stage import Stage, StageOutput, register


@register
class FakeSimulate(Stage):
    name = "simulate"
    version = 1
    fan_out = "motion"
    outputs = ("garment.npz",)

    @classmethod
    def needs(cls, params, project, motion=None):
        return {"ingest": StageOutput("ingest")}

    def run(self, ctx):
        import numpy as np

        from stages.fit_appearance import body_frames
        from stages.ingest import load_ingested

        cap = load_ingested(ctx.input("ingest"))
        clip = ctx.motion["source"].partition(":")[2]
        window = cap.clip_slice(clip)
        positions = cap["garment_frames"][window]
        with open(ctx.out / "garment.npz", "wb") as fh:
            np.savez(fh, positions=positions.astype(np.float32),
                     body_vertices=body_frames(cap, window).astype(np.float32),
                     frame_start=np.int64(int(cap["frame_range"][0]) + window.start),
                     fps=np.float64(cap.fps), ok=np.ones(len(positions), bool))
