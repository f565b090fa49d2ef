"""The capture generator end to end at a tiny size: a valid capture, reproduced byte for byte."""
import hashlib
from pathlib import Path

import pytest

pytest.importorskip("newton", reason="the [synth] extra is installed by make test")
from stages.capture.blender_render import blender_available  # noqa: E402

TINY = dict(frames_per_clip=3, cameras=2, image_size=32, render_samples=4, settle_frames=2,
            garment_resolution=0.25, newton_substeps=10, newton_iterations=5, body_meshes=True)


def digests(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
@pytest.mark.skipif(not blender_available()[0], reason="the Blender venv (.venv-blender) is built by make test")
def test_generator_makes_a_valid_capture_reproducibly(tmp_path):
    from stages.capture import load_capture
    from stages.synth import SynthParams, generate_capture

    params = SynthParams(**TINY)
    generate_capture(params, tmp_path / "a")
    generate_capture(params, tmp_path / "b")
    cap = load_capture(tmp_path / "a")
    assert [c.name for c in cap.clips] == ["train", "test"] and cap.num_frames == 6
    assert (tmp_path / "a" / "truth" / "groundtruth.json").exists()
    assert digests(tmp_path / "a") == digests(tmp_path / "b")
    # the body both as a rig and as per-frame meshes, which are the rig's own skinning
    import numpy as np

    from stages.capture.format import read_ply

    plys = sorted((tmp_path / "a" / "body").glob("*.ply"))
    assert len(plys) == cap.num_frames and (tmp_path / "a" / "body" / "rig.npz").exists()
    from stages.capture import make_scene

    scene = make_scene(garment="skirt", frames_per_clip=3, garment_resolution=0.25)
    np.testing.assert_allclose(read_ply(plys[-1]).vertices, scene.body_frames[-1], atol=1e-6)
