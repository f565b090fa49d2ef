"""The hard-case stability suite at CI scale (issue 5 item 3) and how it reports failures."""
import dataclasses
import json

import numpy as np
import pytest

from stages import stress
from stages.stress import CASES, StressCase, resolve_settings, run_stress_suite

CI = resolve_settings("ci")


@pytest.fixture(scope="module")
def suite():
    return run_stress_suite(scale="ci")


def _table(report):
    return "\n".join(f"  {c['name']:24s} ok={c['ok']} frames={c['frames']} wall={c['wall_s']:.1f}s "
                     f"stretch={c['max_edge_stretch']} depth={c['max_depth_m']} {c['reason']}" for c in report["cases"])


@pytest.mark.slow
def test_ci_suite_succeeds_on_every_case(suite):
    print("\n" + _table(suite))
    print("scene warnings:", *suite["scene_warnings"], sep="\n  ")
    assert [c["name"] for c in suite["cases"]] == list(CASES)
    assert suite["success_rate"] == 1.0, "failed cases:\n" + _table(suite)
    assert suite["n_ok"] == suite["n_cases"] == len(CASES) and suite["failed_cases"] == []
    json.dumps(suite, allow_nan=False)  # plain JSON, no NaN/inf


@pytest.mark.slow
def test_ci_suite_reports_frames_and_checks_of_every_case(suite):
    for case in suite["cases"]:
        want = CASES[case["name"]].frames(CI)
        assert case["frames"] == want > 0, case["name"]
        assert len(case["substeps_taken"]) == want, case["name"]
        assert case["failed_frame"] is None and case["reason"] == "" and case["failures"] == []
        assert 1.0 <= case["max_edge_stretch"] <= 3.0
        assert 0.0 <= case["max_depth_m"] <= CI.dx
        assert case["wall_s"] > 0 and case["sim_s"] > 0
        assert min(case["substeps_taken"]) >= case["substeps_requested"]
        assert "attachment_gap_m" in case["facts"]
        assert bool(case.get("scene_warnings")) == (case["facts"]["attachment_gap_m"] > CI.dx / 2)
    by = {c["name"]: c for c in suite["cases"]}
    assert by["long_run"]["frames"] == 100  # "ci" runs 100 frames; "full" 1000
    assert min(by["one_substep"]["substeps_taken"]) > 1 and by["one_substep"]["substeps_requested"] == 1
    # the stiff cloth's wave speed is 10x: the elastic bound asks ~10x the substeps of the default
    assert min(by["stiff_e"]["substeps_taken"]) >= 8 * max(by["one_substep"]["substeps_taken"])
    # the premises hold: the scenes are the hard cases they claim to be
    assert by["fast_spin"]["facts"]["peak_turns_per_second"] >= 2.0 - 1e-3
    assert by["fast_spin"]["facts"]["frames_at_2_turns_per_second"] >= 3
    assert by["teleport"]["facts"]["teleport_m"] >= 0.1 - 1e-9
    assert by["garment_inside"]["facts"]["start_depth_max_m"] >= 0.015
    assert by["garment_inside"]["pushed_out_vertices"] > 0  # the start-up push-out did its job
    assert by["jump"]["facts"]["feet_peak_height_m"] >= 0.1 and by["jump"]["facts"]["landed"]
    assert by["degenerate_triangles"]["facts"]["zero_area_triangles"] >= 1
    assert by["degenerate_triangles"]["facts"]["sliver_triangles"] >= 1
    assert by["self_intersecting_body"]["facts"]["body_variant"] == "interpenetrating"
    assert by["self_intersecting_body"]["facts"]["buried_body_face_share"] >= stress.MIN_BURIED_SHARE
    # and no case starts with the garment threaded through the body (a start no cloth can be in)
    assert all(c["facts"]["start_edges_through_body"] == 0 for c in suite["cases"]), \
        [(c["name"], c["facts"]["start_edges_through_body"]) for c in suite["cases"]]


# ---- failures are reported, with frame and reason, and lower the success rate -----------


def _deep_inside(settings, n):
    """Absurd input: the garment's free vertices start 10 cm inside the body, push-out off."""
    base = CASES["garment_inside"].build(settings, n)
    body = stress._body("default", settings)
    movable = np.ones(len(base.rest), bool)
    movable[base.attachment[0]] = False
    start, _ = stress._push_inside(body, base.rest, movable, 0.10)
    return dataclasses.replace(base, initial=start, resolve_initial_penetration=False, premise=[])


def test_injected_failure_is_reported_with_frame_and_reason():
    bad = StressCase("deep_inside", "garment 10 cm inside the body, no push-out", _deep_inside, 2, 2)
    partial = []
    report = run_stress_suite(["soft_e", bad], frames=2, on_case=partial.append)
    good, failed = report["cases"]
    # after each case, the report so far (a stopped long run keeps what it finished)
    assert [p["n_cases"] for p in partial] == [1, 2] and partial[0]["success_rate"] == 1.0
    assert partial[0]["cases_planned"] == ["soft_e", "deep_inside"]
    assert good["ok"] and good["name"] == "soft_e"
    assert not failed["ok"] and failed["name"] == "deep_inside"
    assert failed["failed_frame"] == 0
    assert failed["reason"].startswith("frame 0: ") and "inside the body" in failed["reason"]
    assert failed["n_failed_frames"] >= 1 and failed["failures"][0]["frame"] == 0
    assert failed["max_depth_m"] > CI.dx
    assert report["success_rate"] == 0.5 and report["failed_cases"] == ["deep_inside"]


def test_disabled_cfl_is_flagged_by_the_case_check():
    """A 1-substep request with the CFL bounds switched off: the solver takes 1 substep, and the
    case must fail saying so (whatever the frames did)."""
    from solver.mpm import SolverConfig

    def build(settings, n):
        scene = CASES["one_substep"].build(settings, n)
        return dataclasses.replace(scene, config=SolverConfig(cfl=1e9, elastic_cfl=1e9))

    case = dataclasses.replace(CASES["one_substep"], name="one_substep_no_cfl", build=build)
    report = run_stress_suite([case], frames=2)
    (row,) = report["cases"]
    assert not row["ok"] and report["success_rate"] == 0.0
    assert row["substeps_taken"] == [1, 1]
    assert "no CFL subdivision" in row["reason"]


def test_monkeypatched_failed_frame_is_reported(monkeypatch):
    """A result with one failed frame (as the solver would flag a stretched edge) lowers the rate."""
    import solver.mpm

    real = solver.mpm.simulate_garment

    def flaky(*args, **kwargs):
        result = real(*args, **kwargs)
        result.ok[0, 2] = False
        result.reasons[0][2] = "frame 2: edge stretch 4.00x > 3x rest"
        return result

    monkeypatch.setattr(solver.mpm, "simulate_garment", flaky)
    report = run_stress_suite(["soft_e"], frames=3)
    (row,) = report["cases"]
    assert not row["ok"] and row["failed_frame"] == 2
    assert row["reason"] == "frame 2: edge stretch 4.00x > 3x rest"
    assert row["failures"] == [{"frame": 2, "reason": "frame 2: edge stretch 4.00x > 3x rest"}]
    assert report["success_rate"] == 0.0


def test_exception_in_a_case_is_a_reported_failure():
    def broken(settings, n):
        raise RuntimeError("scene could not be built")

    ok_case = StressCase("quick", "a trivial scene", CASES["soft_e"].build, 1, 1)
    report = run_stress_suite([StressCase("broken", "raises", broken, 2, 2), ok_case])
    broken_row, quick = report["cases"]
    assert not broken_row["ok"] and broken_row["failed_frame"] is None
    assert broken_row["reason"] == "exception: RuntimeError: scene could not be built"
    assert "traceback" in broken_row
    assert quick["ok"] and quick["frames"] == 1
    assert report["success_rate"] == 0.5


def test_premise_not_met_fails_the_case():
    """A teleport 'case' whose body does not move would pass the physics checks; the premise check
    fails it so the suite cannot silently stop testing the glitch."""
    def build(settings, n):
        scene = CASES["teleport"].build(settings, n)
        still = np.repeat(scene.body_frames[:1], len(scene.body_frames), axis=0)
        scene = dataclasses.replace(scene, body_frames=still, premise=[])
        jump = float(np.linalg.norm(still[1] - still[0], axis=1).min())
        if jump < 0.1:
            scene.premise.append(f"the body moves only {jump * 100:.1f} cm")
        return scene

    case = dataclasses.replace(CASES["teleport"], name="no_teleport", build=build)
    (row,) = run_stress_suite([case], frames=2)["cases"]
    assert not row["ok"] and row["failed_frame"] is None
    assert row["reason"].startswith("case requirement not met: the body moves only 0.0 cm")


def test_unknown_case_and_scale_are_errors():
    with pytest.raises(ValueError, match="unknown stress case 'nope'"):
        run_stress_suite(["nope"])
    with pytest.raises(ValueError, match="unknown scale"):
        run_stress_suite(scale="huge")


def test_full_scale_settings():
    full = resolve_settings("full")
    assert full.long_run_frames == 1000 and full.garment_resolution == 1.0
    # the grid is fine enough for the full-scale skirt's edges (coarser grids tear its band)
    from solver.mpm.resolution import resolution_warning
    from stages.capture import make_garment, make_mannequin

    skirt = make_garment("skirt", make_mannequin("default"), resolution=full.garment_resolution)
    assert resolution_warning(skirt.vertices, skirt.faces, full.dx) is None
    assert CASES["long_run"].frames(full) == 1000
    assert all(CASES[n].frames(full) >= 48 for n in CASES)


def test_full_scale_scenes_are_the_hard_cases_they_claim():
    """Build (not simulate) at "full" scale the cases whose scene depends on the scale (motion
    timing, body and garment resolution): their premises hold there too."""
    full = resolve_settings("full")
    for name in ("self_intersecting_body", "fast_spin", "jump", "garment_inside", "degenerate_triangles"):
        case = CASES[name]
        scene = case.build(full, case.frames(full))
        assert scene.premise == [], (name, scene.premise)
        assert len(scene.body_frames) == case.frames(full) + 1
        assert scene.facts["garment_vertices"] >= 2800, name


def test_buried_faces_tell_a_self_intersecting_body_from_a_clean_one():
    """The self-intersecting case's premise: faces of the variant lie inside another body part
    (thighs through each other, upper arms through the chest); none of the default body's do."""
    variant, default = stress._body("interpenetrating", CI), stress._body("default", CI)
    assert stress.buried_faces(default.faces, default.vertices) == 0
    assert stress.buried_faces(variant.faces, variant.vertices) >= stress.MIN_BURIED_SHARE * len(variant.faces)


def test_threaded_start_is_measured_and_warned():
    """An edge through the body with both ends outside (cloth threaded on a limb) is found."""
    scene = CASES["soft_e"].build(CI, 1)
    facts = {}
    assert stress.threading_warnings(scene, CI, facts) == [] and facts["start_edges_through_body"] == 0
    body_x = np.asarray(scene.body_frames[0])
    centre = body_x.mean(axis=0)
    rod = np.array([centre - [0.6, 0.0, 0.0], centre + [0.6, 0.0, 0.0]])  # ends outside, middle through the torso
    threaded = dataclasses.replace(scene, rest=rod, initial=None, faces=np.array([[0, 1, 1]]))
    (warning,) = stress.threading_warnings(threaded, CI, facts)
    assert facts["start_edges_through_body"] >= 1 and facts["start_edge_depth_max_m"] > 0.05
    assert "threaded" in warning


def test_attachment_gap_is_measured_and_warned():
    """Where the solver would move the band in the first substep (its start position is not where
    the attachment, normal offset included, puts it), the case says so."""
    scene = CASES["soft_e"].build(CI, 1)
    gap, _ = stress.attachment_gap(scene)
    assert gap < 1e-4  # with its normal offset the band starts exactly where the solver holds it
    facts = {}
    assert stress.attachment_warnings(scene, CI, facts) == [] and facts["attachment_gap_m"] == gap
    ids = scene.attachment[0]
    moved = scene.rest.copy()
    moved[ids[0]] += [0.0, 0.0, 0.1]
    far = dataclasses.replace(scene, initial=moved)
    gap, vertex = stress.attachment_gap(far)
    assert vertex == ids[0] and gap > 0.09
    (warning,) = stress.attachment_warnings(far, CI, {})
    assert f"attached vertex {ids[0]}" in warning


@pytest.mark.slow
def test_ci_suite_succeeds_through_the_pipelined_frame_loop(monkeypatch):
    """Every hard case with the CUDA frame loop (no in-frame checks, a roomy first box, each
    frame set up from bounds before the last one's result is taken): the bounds fail where the
    motion jumps (the teleport, the jump's landing) and those frames run again, and every case
    still succeeds."""
    import solver.mpm
    from solver.mpm import SolverConfig

    config = SolverConfig(check_every=0, first_box_headroom=1.6, growth_factor=1.3, pipeline_frames=True)
    real, kept, missed = solver.mpm.simulate_garment, [], []

    def counted(*args, **kwargs):
        result = real(*args, **kwargs)
        kept.append(result.timing["frames_ahead"])
        missed.append(result.timing["ahead_misses"])
        return result

    def piped(case):
        def build(settings, n):
            scene = case.build(settings, n)
            assert scene.config is None  # the suite's own cases use the default config
            return dataclasses.replace(scene, config=config)
        return dataclasses.replace(case, build=build)

    monkeypatch.setattr(solver.mpm, "simulate_garment", counted)
    report = run_stress_suite([piped(case) for case in CASES.values()])
    assert report["success_rate"] == 1.0, "failed cases:\n" + _table(report)
    assert len(kept) == len(CASES) and sum(kept) > 100 and sum(missed) >= 1
