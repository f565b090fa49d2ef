"""The report builder on fake stage folders: every number comes from an input file."""
import json
from html.parser import HTMLParser
from pathlib import Path

import pytest

from fake_build import make_fake_build, resolve, shown_matches


def read(inputs, name, file):
    return json.loads((Path(inputs[name]) / file).read_text())


class KeyedText(HTMLParser):
    """Text of every element with a data-key attribute, and every <img> src."""

    def __init__(self):
        super().__init__()
        self.keys, self.imgs, self._stack = {}, [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a["src"])
            return
        self._stack.append(a.get("data-key"))
        if a.get("data-key"):
            self.keys[a["data-key"]] = ""

    def handle_endtag(self, tag):
        if tag != "img" and self._stack:
            self._stack.pop()

    def handle_data(self, data):
        for key in self._stack:
            if key:
                self.keys[key] += data


def test_accuracy_rows_come_from_eval_files(fake_report):
    inputs, out, report = fake_report
    ep = read(inputs, "eval_physics", "eval_physics.json")
    ea = read(inputs, "eval_appearance", "eval_appearance.json")
    rows = {r["config"]: r for r in report["accuracy"]["test"]["rows"]}
    assert rows["full"]["cd_x1e3"] == ep["fitted"]["cd_x1e3"] and rows["full"]["psnr"] == ea["psnr"]
    assert rows["full"]["fscore"] == ep["fitted"]["fscore"] and rows["full"]["ssim"] == ea["ssim"]
    assert rows["− anisotropy"]["cd_x1e3"] == ep["isotropic"]["cd_x1e3"]
    assert rows["− physics"]["fscore"] == ep["default"]["fscore"]
    assert rows["− shadow"]["psnr"] == ea["psnr_no_shadow"] and rows["− shadow"]["ssim"] == ea["ssim_no_shadow"]
    assert rows["− shadow"]["cd_x1e3"] is None and rows["− anisotropy"]["psnr"] is None
    assert report["missing"] == []


def test_published_figures_are_labelled(fake_report):
    _, out, report = fake_report
    assert report["published"]["label"] == "published figures, ActorsHQ/4D-DRESS, other data"
    page = (out / "index.html").read_text()
    assert page.count("published figures, ActorsHQ/4D-DRESS, other data") >= 2
    methods = {(r["dataset"], r["method"]) for r in report["published"]["accuracy"]}
    assert ("ActorsHQ", "MPMAvatar") in methods and ("ActorsHQ", "PhysAvatar") in methods


def test_stress_speed_peer_and_stage_times(fake_report):
    inputs, out, report = fake_report
    stress = read(inputs, "stress", "stress.json")
    assert report["stress"]["success_rate"] == stress["success_rate"]
    assert [c["name"] for c in report["stress"]["cases"]] == [c["name"] for c in stress["cases"]]
    assert report["stress"]["cases"][2]["reason"] == stress["cases"][2]["reason"]
    se = read(inputs, "speed_error", "speed_error.json")
    assert report["speed_error"]["settings"] == se["settings"]
    assert (out / report["speed_error"]["plot"]).stat().st_size > 1000
    # times span more than a decade: log x axis; the default is marked in the table
    assert report["speed_error"]["plot_scales"]["cd_x1e3_vs_gt"]["x"] == "log"
    assert '<tr class="default">' in (out / "index.html").read_text()
    assert report["peer"] == read(inputs, "peer", "peer.json")
    by_task = {s["task"]: s for s in report["stages"]}
    for name, folder in inputs.items():
        prov = json.loads((folder / "avatarbake.provenance.json").read_text())
        assert by_task[prov["task"]]["wall_s"] == prov["wall_s"]
    assert by_task["fit_physics"]["device"] == "cpu"
    assert by_task["ingest"]["device_recorded"] is False


def test_filmstrip_and_overlay_files(fake_report):
    inputs, out, report = fake_report
    (strip,) = report["filmstrips"]
    assert strip["camera"] == "turntable" and len(strip["images"]) == 4
    for im in strip["images"]:
        src = Path(inputs["render[test]"]) / "frames" / "turntable" / f"{im['frame']:05d}.png"
        assert (out / im["src"]).read_bytes() == src.read_bytes()
    (overlay,) = report["overlays"]
    assert overlay["frames"] == [4, 5, 6, 7] and (out / overlay["src"]).stat().st_size > 1000


def test_every_shown_number_equals_report_json(fake_report):
    _, out, report = fake_report
    parser = KeyedText()
    parser.feed((out / "index.html").read_text())
    assert len(parser.keys) > 60
    bad = {k: (t, resolve(report, k)) for k, t in parser.keys.items() if not shown_matches(t, resolve(report, k))}
    assert not bad
    for src in parser.imgs:
        assert not src.startswith(("http:", "https:", "/")) and (out / src).is_file(), src
    assert json.loads((out / "report.json").read_text())["stress"] == report["stress"]


def test_numbers_follow_the_inputs(tmp_path):
    """Two builds from different fake numbers: every non-published value in the page changes with
    its input (no number is typed into the builder)."""
    from stages.report_html import build_report

    reports = []
    for seed in (1, 2):
        inputs = make_fake_build(tmp_path / f"b{seed}", seed=seed)
        build_report(inputs, tmp_path / f"b{seed}" / "report")
        parser = KeyedText()
        parser.feed((tmp_path / f"b{seed}" / "report" / "index.html").read_text())
        reports.append(parser.keys)
    fixed = (".dx", "success_rate_pct", "fit.physics.density")   # set, not drawn, by fake_build
    floats = [k for k in reports[0] if not k.startswith("published.") and "." in reports[0][k]
              and not k.endswith(fixed) and reports[0][k] != "0"]
    assert len(floats) > 30
    assert all(reports[0][k] != reports[1][k] for k in floats), [k for k in floats if reports[0][k] == reports[1][k]]
    published = [k for k in reports[0] if k.startswith("published.")]
    assert published and all(reports[0][k] == reports[1][k] for k in published)


@pytest.mark.parametrize("skip", [("render", "eval_appearance", "stress", "peer"),
                                  ("ingest", "simulate", "speed_error", "eval_physics")])
def test_missing_stages_still_report(tmp_path, skip):
    from stages.report_html import build_report

    inputs = make_fake_build(tmp_path / "out", skip=skip)
    report = build_report(inputs, tmp_path / "report")
    page = (tmp_path / "report" / "index.html").read_text()
    for name in skip:
        if name != "ingest":
            assert name in report["missing"]
    if "render" in skip:
        assert report["filmstrips"] == [] and "No render output" in page
    if "peer" in skip:
        assert report["peer"] is None and "No peer output" in page
    if "speed_error" in skip:
        assert report["speed_error"] is None and not (tmp_path / "report" / "img" / "speed_error.png").exists()
    if "eval_physics" in skip:
        rows = report["accuracy"]["test"]["rows"]
        assert rows[0]["cd_x1e3"] is None and rows[0]["psnr"] is not None


def test_empty_build(tmp_path):
    from stages.report_html import build_report

    report = build_report({}, tmp_path / "report")
    assert report["stages"] == [] and report["accuracy"] == {}
    assert "published figures" in (tmp_path / "report" / "index.html").read_text()
