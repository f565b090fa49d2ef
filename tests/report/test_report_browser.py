"""The report in a real browser: headless Chromium (Debian package `chromium`) opens index.html
from file://, every <img> must have loaded, every number shown with a data-key must equal the
value at that path in report.json, and a full-page screenshot is saved to the test's tmp dir.

Skips only when no chromium binary is on PATH (``make test`` installs the Debian package)."""
import json
import shutil

import pytest

from cdp import Browser, find_chromium
from fake_build import resolve, shown_matches

CHROMIUM = find_chromium()

PAGE_STATE = """(() => {
  const imgs = Array.from(document.images).map(i => ({src: i.getAttribute('src'), complete: i.complete,
                                                      w: i.naturalWidth, h: i.naturalHeight}));
  const keys = Array.from(document.querySelectorAll('[data-key]')).map(e => [e.dataset.key, e.textContent]);
  return {imgs, keys, title: document.title, h2: Array.from(document.querySelectorAll('h2')).map(h => h.textContent)};
})()"""


def check_page(index, screenshot):
    report = json.loads((index.parent / "report.json").read_text())
    with Browser(CHROMIUM) as browser:
        session = browser.open(index.resolve().as_uri())
        state = browser.evaluate(session, PAGE_STATE)
        browser.screenshot(session, screenshot)
    assert state["imgs"], "the page shows no image"
    broken = [i for i in state["imgs"] if not (i["complete"] and i["w"] > 0)]
    assert not broken, broken
    assert len(state["keys"]) > 20
    wrong = [(k, t, resolve(report, k)) for k, t in state["keys"] if not shown_matches(t, resolve(report, k))]
    assert not wrong, wrong
    assert screenshot.stat().st_size > 10_000
    return state


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (Debian: apt-get install -y chromium)")
def test_report_in_headless_chromium(fake_report, tmp_path):
    """Opened from a copy of the report folder (the stage inputs out of reach): it is self-contained."""
    inputs, out, report = fake_report
    moved = shutil.copytree(out, tmp_path / "report")
    state = check_page(moved / "index.html", tmp_path / "report.png")
    # every section is on the page, and the filmstrip, overlay, speed-error and stage plots loaded
    assert [h[:3] for h in state["h2"]][:6] == ["(a)", "(b)", "(c)", "(d)", "(e)", "(f)"]
    srcs = {i["src"] for i in state["imgs"]}
    assert report["speed_error"]["plot"] in srcs and report["overlays"][0]["src"] in srcs
    assert {im["src"] for im in report["filmstrips"][0]["images"]} <= srcs
    keys = dict(state["keys"])
    assert keys["accuracy.test.rows.0.cd_x1e3"].strip() != "—"
    assert "stress.success_rate_pct" in keys and "peer.rows.0.s_per_frame" in keys
