"""Scene colliders read from USD (usd_io.scene) through the body's mesh-collider projection.

* A cloth patch dropped onto a chair-seat box read from a USD file comes to rest on it (no vertex
  deeper than one dx inside the box, kinetic energy decays); without the scene it falls past.
* An animated (time-sampled) plate pushes the cloth up with it.
* The reader: world transforms, time samples, triangulation, units/up-axis conversion, errors.
"""

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from solver.mpm import simulate_garment
from solver.mpm.scene import append_colliders
from solver_scenes import CLOTH, sheet
from usd_io.scene import SceneColliderError, read_scene_colliders

DX = 0.03
FPS = 25.0
SEAT_LO = np.array([-0.15, 0.42, -0.15])  # the chair seat: a 30 x 6 x 30 cm box
SEAT_HI = np.array([0.15, 0.48, 0.15])
BOX_QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]  # outward


def box_points(lo, hi):
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def write_mesh(stage, path, points, counts, indices, time_points=None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreateFaceVertexCountsAttr(list(counts))
    mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.ravel(indices)])
    attr = mesh.CreatePointsAttr()
    if time_points is None:
        attr.Set([Gf.Vec3f(*map(float, p)) for p in points])
    else:
        for t, pts in time_points.items():
            attr.Set([Gf.Vec3f(*map(float, p)) for p in pts], Usd.TimeCode(t))
    return mesh


def new_scene(path, up="Y", mpu=1.0, tcps=FPS):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetTimeCodesPerSecond(tcps)
    UsdGeom.Xform.Define(stage, "/Scene")
    return stage


@pytest.fixture(scope="module")
def chair_file(tmp_path_factory):
    """The seat box as quads, placed by a parent transform (the mesh's own points are centred)."""
    path = tmp_path_factory.mktemp("scene") / "chair.usda"
    stage = new_scene(path)
    xf = UsdGeom.Xform.Define(stage, "/Scene/Chair")
    centre = 0.5 * (SEAT_LO + SEAT_HI)
    xf.AddTranslateOp().Set(Gf.Vec3d(*centre))
    half = 0.5 * (SEAT_HI - SEAT_LO)
    write_mesh(stage, "/Scene/Chair/Seat", box_points(-half, half), [4] * 6, BOX_QUADS)
    stage.GetRootLayer().Save()
    return path


def depth_in_box(x, lo, hi):
    """Depth of points inside the axis-aligned box (0 outside)."""
    inside = np.all((x > lo) & (x < hi), axis=-1)
    d = np.minimum(x - lo, hi - x).min(axis=-1)
    return np.where(inside, d, 0.0)


def no_body(n_frames):
    return np.zeros((0, 3), np.int32), np.zeros((n_frames, 0, 3))


def drop(scene_faces=None, scene_points=None, n_frames=16, y0=SEAT_HI[1] + 0.15):
    v, f = sheet(9, 9, 0.2, 0.2, y0)
    bf, bx = no_body(n_frames)
    closed = None
    if scene_faces is not None:
        bf, bx, closed = append_colliders(bf, bx, scene_faces, scene_points)
    return simulate_garment(v, f, None, bf, bx, FPS, [CLOTH], DX, 10, closed_body_faces=closed), v


def test_cloth_rests_on_a_chair_seat_read_from_usd(chair_file):
    sc = read_scene_colliders(chair_file, seconds=np.arange(16) / FPS)
    assert not sc.animated and sc.faces.shape == (12, 3) and sc.points.shape == (16, 8, 3)
    np.testing.assert_allclose(sc.points[0].min(0), SEAT_LO, atol=1e-6)  # world space: the parent's translate
    r, _ = drop(sc.faces, sc.points)
    assert r.success[0], r.first_failure(0)
    x = r.positions[0]
    assert depth_in_box(x, SEAT_LO, SEAT_HI).max() <= DX  # never deeper than one dx in the seat
    assert x[-1, :, 1].min() > SEAT_HI[1] - DX and x[-1, :, 1].max() < SEAT_HI[1] + 2 * DX  # resting on top
    rms = np.sqrt((r.velocities[0] ** 2).sum(-1).mean(-1))
    assert rms.max() > 0.3 and rms[-1] < 0.05 * rms.max() and rms[-1] < 0.02  # it fell, then came to rest
    ke = 0.5 * (r.velocities[0] ** 2).sum(-1).mean(-1)
    assert ke[-1] < 1e-3 * ke.max() and ke[-4:].max() < 1e-2 * ke.max()  # decayed, no rebound


def test_without_the_scene_the_cloth_falls_past_the_seat():
    r, _ = drop()
    assert r.positions[0, -1, :, 1].max() < SEAT_LO[1] - 0.5  # 0.6 s of free fall: ~1.7 m
    # and the depth probe/push-out saw no closed body: nothing was checked against the scene
    assert r.max_depth[0].max() == 0.0


def test_animated_plate_pushes_the_cloth(tmp_path):
    """A time-sampled open plate (two triangles, like a floor) rises at 1 m/s into a cloth
    falling onto it; after contact the cloth moves up with the plate, above it."""
    path = tmp_path / "lift.usda"
    stage = new_scene(path)
    n = 14
    speed = 1.0
    plate0 = np.array([[-0.3, 0.0, -0.3], [-0.3, 0.0, 0.3], [0.3, 0.0, 0.3], [0.3, 0.0, -0.3]])  # up-facing
    samples = {float(i): plate0 + [0.0, speed * i / FPS, 0.0] for i in range(n)}
    write_mesh(stage, "/Scene/Plate", None, [4], [0, 1, 2, 3], time_points=samples)
    stage.GetRootLayer().Save()
    sc = read_scene_colliders(path, seconds=np.arange(n) / FPS)
    assert sc.animated and sc.faces.shape == (2, 3)
    np.testing.assert_allclose(sc.points[:, :, 1].mean(1), speed * np.arange(n) / FPS, atol=1e-6)
    r, _ = drop(sc.faces, sc.points, n_frames=n, y0=0.1)
    assert r.success[0], r.first_failure(0)
    x, v = r.positions[0], r.velocities[0]
    plate_y = sc.points[:, 0, 1]
    assert (x[:, :, 1].min(1) > plate_y - DX).all()  # never pushed through the plate
    assert v[-1, :, 1].mean() == pytest.approx(speed, rel=0.1)  # carried up at the plate's speed
    assert x[-1, :, 1].mean() > 0.1 + 0.3  # 0.52 s later it is far above where it started


def test_reader_transforms_units_up_axis_and_time_samples(tmp_path):
    """A Z-up, centimetre scene with an animated transform reads as metres, Y up, per frame."""
    path = tmp_path / "zup_cm.usda"
    stage = new_scene(path, up="Z", mpu=0.01, tcps=50.0)
    xf = UsdGeom.Xform.Define(stage, "/Scene/Door")
    op = xf.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 0.0)
    op.Set(Gf.Vec3d(100, 0, 0), 50.0)  # 1 m along x over 1 s
    # a pentagon (fan-triangulated to 3) in the z = 200 cm plane (2 m up), and a triangle
    pent = np.array([[0, 0, 200], [10, 0, 200], [12, 10, 200], [5, 15, 200], [-2, 10, 200]], float)
    write_mesh(stage, "/Scene/Door/Lintel", pent, [5], range(5))
    write_mesh(stage, "/Scene/Floor", np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0]], float), [3], [0, 1, 2])
    stage.GetRootLayer().Save()
    sc = read_scene_colliders(path, seconds=[0.0, 0.5, 1.0])
    assert sc.conversion == "metersPerUnit 0.01 -> 1, upAxis Z -> Y"
    assert sc.faces.shape == (4, 3) and sc.points.shape == (3, 8, 3) and sc.animated
    lintel = sc.points[:, :5]
    np.testing.assert_allclose(lintel[:, 0], [[0, 2, 0], [0.5, 2, 0], [1, 2, 0]], atol=1e-6)  # Z up -> Y up, cm -> m
    floor = sc.points[:, 5:]
    np.testing.assert_allclose(floor[0], [[0, 0, 0], [1, 0, 0], [0, 0, -1]], atol=1e-6)  # (x, y, z) -> (x, z, -y)
    # the lintel's upward (+Z) normal stays upward (+Y): the conversion is a rotation
    a, b, c = lintel[0][sc.faces[0]]
    assert np.cross(b - a, c - a)[1] > 0
    with pytest.raises(SceneColliderError, match="zup_cm.usda: metersPerUnit 0.01 -> 1, upAxis Z -> Y would be needed"):
        read_scene_colliders(path, convert=False)


def test_reader_errors_name_the_file_and_problem(tmp_path):
    empty = tmp_path / "empty.usda"
    st = new_scene(empty)
    st.GetRootLayer().Save()
    with pytest.raises(SceneColliderError, match=r"empty.usda: no UsdGeom.Mesh"):
        read_scene_colliders(empty)
    with pytest.raises(SceneColliderError, match="missing.usda: scene file not found"):
        read_scene_colliders(tmp_path / "missing.usda")
    nan = tmp_path / "nan.usda"
    st = new_scene(nan)
    write_mesh(st, "/Scene/Bad", np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 1]]), [3], [0, 1, 2])
    st.GetRootLayer().Save()
    with pytest.raises(SceneColliderError, match=r"nan.usda: /Scene/Bad: 1 non-finite points"):
        read_scene_colliders(nan)
    counts = tmp_path / "counts.usda"
    st = new_scene(counts)
    write_mesh(st, "/Scene/Bad", np.eye(3), [3, 2], [0, 1, 2, 0, 1])
    st.GetRootLayer().Save()
    with pytest.raises(SceneColliderError, match=r"counts.usda: /Scene/Bad: face 1 has 2 vertices"):
        read_scene_colliders(counts)
    sums = tmp_path / "sums.usda"
    st = new_scene(sums)
    write_mesh(st, "/Scene/Bad", np.eye(3), [4], [0, 1, 2])
    st.GetRootLayer().Save()
    with pytest.raises(SceneColliderError, match=r"sums.usda: /Scene/Bad: faceVertexCounts sum to 4 but there are 3"):
        read_scene_colliders(sums)


def test_simulate_stage_keys_the_scene_file():
    """The simulate stage declares the scene file as a project input (its content is in the key)."""
    from pipeline.stage import ProjectPath
    from stages.simulate import Simulate, SimulateParams

    motion = {"name": "test", "source": "capture:test"}
    assert "scene" not in Simulate.needs(SimulateParams(), None, motion)
    assert Simulate.needs(SimulateParams(scene="scenes/chair.usda"), None, motion)["scene"] == ProjectPath("scenes/chair.usda")


def test_body_and_scene_together(tmp_path):
    """A sheet draped over the body (a closed sphere) with a floor from a USD scene under it: the
    corners that hang past the floor height without the scene rest on the floor with it, and the
    depth check still measures the body alone (the floor is an open plane)."""
    from solver_scenes import icosphere, static_frames

    floor_y = -0.01
    path = tmp_path / "floor.usda"
    stage = new_scene(path)
    write_mesh(stage, "/Scene/Floor", np.array([[-1, floor_y, -1], [-1, floor_y, 1], [1, floor_y, 1], [1, floor_y, -1]]), [4], [0, 1, 2, 3])
    stage.GetRootLayer().Save()
    n = 21
    sv, sf = icosphere(2, 0.1)
    sc = read_scene_colliders(path, seconds=np.arange(n) / FPS)
    bf, bx, closed = append_colliders(sf, static_frames(sv, n), sc.faces, sc.points)
    assert closed == len(sf) and bf.shape[0] == len(sf) + 2
    v, f = sheet(13, 13, 0.45, 0.45, 0.16)
    with_floor = simulate_garment(v, f, None, bf, bx, FPS, [CLOTH], DX, 10, closed_body_faces=closed)
    without = simulate_garment(v, f, None, sf, static_frames(sv, n), FPS, [CLOTH], DX, 10)
    assert with_floor.success[0] and without.success[0], (with_floor.first_failure(0), without.first_failure(0))
    assert without.positions[0, -1, :, 1].min() < floor_y - 2 * DX  # the corners hang past the floor height
    y = with_floor.positions[0, :, :, 1]
    assert y.min() > floor_y - DX  # with the floor they never go deeper than dx below it
    assert y[-1].min() < floor_y + 2 * DX  # and rest on it (in the contact band; measured 1.6 dx)
    assert with_floor.max_depth[0].max() <= DX  # vs the sphere: the only closed collider
