"""report.html in a real browser (Debian's chromium, headless, file URL, network blocked).

A copy of the page with a probe script (the report itself has no script) records load errors, console
errors, each image's decode status and the page width into the DOM, which ``--dump-dom`` prints. The
screenshot is kept in ``out/browser/report.png`` (and the test's tmp dir) for a person to look at.
``scripts/test`` installs chromium as root or in CI, where a missing chromium fails this test; elsewhere
(a laptop) it only prints the install command, and this test skips saying so.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from report_helpers import make_run_result

from msotool.report import write_outputs

WIDTH, HEIGHT = 1400, 2000

PROBE = """<script>
window.__errors = [];
window.addEventListener("error", function (e) {
  var t = e.target;
  window.__errors.push(
    t && t.tagName ? "resource failed: " + t.tagName + " " + (t.alt || "") : "error: " + e.message);
}, true);
window.addEventListener("unhandledrejection", function (e) {
  window.__errors.push("rejection: " + e.reason);
});
["error", "warn"].forEach(function (level) {
  var orig = console[level];
  console[level] = function () {
    window.__errors.push("console." + level + ": " + Array.prototype.join.call(arguments, " "));
    orig.apply(console, arguments);
  };
});
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var pre = document.createElement("pre");
  pre.id = "__probe";
  pre.textContent = JSON.stringify({
    images: imgs.map(function (i) {
      return {alt: i.alt, complete: i.complete, w: i.naturalWidth, h: i.naturalHeight,
              shown_w: i.getBoundingClientRect().width};
    }),
    errors: window.__errors,
    resources: performance.getEntriesByType("resource").map(function (r) { return r.name; }),
    scroll_width: document.documentElement.scrollWidth,
    inner_width: window.innerWidth,
    title: document.title
  });
  document.body.appendChild(pre);
});
</script>"""


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if must_have_chromium():
            pytest.fail("chromium is not installed (scripts/test installs Debian's chromium)")
        pytest.skip(f"chromium is not installed: {INSTALL} (scripts/test does it only as root or in CI)")
    return exe


INSTALL = "sudo apt-get install chromium"


def must_have_chromium() -> bool:
    """In CI or as root scripts/test installs chromium, so there a missing one is a failure."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes") or os.geteuid() == 0


def run_chromium(args: list[str], profile: Path, timeout_s: float = 90.0) -> subprocess.CompletedProcess[str]:
    cmd = [
        chromium(),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-extensions",
        "--hide-scrollbars",
        "--host-resolver-rules=MAP * ~NOTFOUND",  # any network access would fail (and show up as an error)
        f"--user-data-dir={profile}",
        f"--window-size={WIDTH},{HEIGHT}",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory) -> Path:  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("browser")
    write_outputs(make_run_result(), d)
    return d


def test_page_loads_without_errors_and_every_image_decodes(report_dir: Path, tmp_path: Path) -> None:
    page = (report_dir / "report.html").read_text(encoding="utf-8")
    probe = report_dir / "probe.html"
    # a control: one broken image the probe must catch (proves the probe can see a failure)
    broken = '<img alt="__broken" src="data:image/png;base64,iVBORw0KGgoAAAA=">'
    probe.write_text(
        page.replace("<head>", "<head>" + PROBE, 1).replace("</body>", broken + "</body>", 1),
        encoding="utf-8",
    )
    proc = run_chromium(["--virtual-time-budget=10000", "--dump-dom", probe.as_uri()], tmp_path / "profile")
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r'<pre id="__probe">(.*?)</pre>', proc.stdout, re.S)
    assert m, "the probe did not report: " + proc.stdout[-500:] + proc.stderr[-1500:]
    probe_data = json.loads(
        m.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&")
    )
    control = [i for i in probe_data["images"] if i["alt"] == "__broken"]
    assert len(control) == 1 and control[0]["w"] == 0, control
    assert probe_data["errors"] == ["resource failed: IMG __broken"]
    images = [i for i in probe_data["images"] if i["alt"] != "__broken"]
    n_figs = len(list((report_dir / "figures").glob("*.png")))
    assert len(images) == n_figs >= 8
    for img in images:
        assert img["complete"] and img["w"] > 0 and img["h"] > 0, img
        assert img["shown_w"] >= 300, img  # every picture is shown large enough to read
    assert all(r.startswith("data:") for r in probe_data["resources"]), probe_data["resources"]
    assert probe_data["scroll_width"] <= probe_data["inner_width"], "the page scrolls sideways"
    assert "msotool report" in probe_data["title"]
    assert "Uncaught" not in proc.stderr


def test_screenshot(report_dir: Path, tmp_path: Path) -> None:
    shot = tmp_path / "report.png"
    proc = run_chromium([f"--screenshot={shot}", (report_dir / "report.html").as_uri()], tmp_path / "profile")
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    import matplotlib.image

    img = matplotlib.image.imread(shot)
    assert img.shape[:2] == (HEIGHT, WIDTH)
    # not a blank page: the dark header and the maps give the screenshot real contrast
    assert float(np.std(img[..., :3])) > 0.1
    assert float(img[:40, :, :3].mean()) < 0.3  # the header band is dark
    keep = Path(__file__).resolve().parents[1] / "out" / "browser"
    keep.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(shot, keep / "report.png")
