"""`hil report`'s page opened in a real headless Chromium: every image decodes to a nonzero
size and the table has one row per setpoint step (and speed source), found by the page
itself: a small script of this test, added to a copy of the page, writes what the browser
loaded into the DOM, which ``--dump-dom`` prints."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.mcapio import schemas
from hil.mcapio.reader import LogReader

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "ma_hori_stable.yaml"
INSTALL = ROOT / "scripts" / "install_host_packages.sh"

#: the browser's own findings, written into the DOM once the page has loaded
PROBE = """<script>
window.addEventListener("load", () => {
  const imgs = [...document.images];
  const out = {
    images: imgs.map(i => ({complete: i.complete, w: i.naturalWidth, h: i.naturalHeight,
                            inline: i.src.startsWith("data:image/png;base64,")})),
    rows: document.querySelectorAll("table.steps tbody tr").length,
    external: [...document.querySelectorAll("[src],[href]")]
      .map(e => e.getAttribute("src") || e.getAttribute("href"))
      .filter(u => !u.startsWith("data:")),
  };
  const pre = document.createElement("pre");
  pre.id = "hil-probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def _chromium() -> str:
    """Chromium's path; installed through the project's set-up when missing, else skip."""
    found = shutil.which("chromium")
    if found is None and INSTALL.exists():
        subprocess.run(["bash", str(INSTALL)], capture_output=True, timeout=900)
        found = shutil.which("chromium")
    if found is None:
        pytest.skip("chromium is not installed and scripts/install_host_packages.sh could not")
    return found


def _browse(chromium: str, page: Path, profile: Path) -> dict:
    argv = [
        chromium,
        "--headless",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=10000",
        "--dump-dom",
        page.as_uri(),
    ]
    if os.geteuid() == 0:
        argv.insert(1, "--no-sandbox")
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    hit = re.search(r'<pre id="hil-probe">(.*?)</pre>', r.stdout, re.S)
    assert hit, f"the probe did not run (status {r.returncode}): {r.stderr[-2000:]}"
    return json.loads(hit[1].replace("&quot;", '"').replace("&amp;", "&"))


def test_page_loads_every_figure_and_a_row_per_step(tmp_path: Path) -> None:
    chromium = _chromium()
    sim = subprocess.run(
        [sys.executable, "-m", "hil", "sim", str(CONFIG), "--log-dir", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    log = Path(json.loads(sim.stdout)["log"])
    out = tmp_path / "report"
    subprocess.run(
        [sys.executable, "-m", "hil", "report", str(log), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    page = (out / "report.html").read_text(encoding="utf-8")
    probed = tmp_path / "probed.html"
    probed.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    found = _browse(chromium, probed, tmp_path / "profile")
    # what the table must hold, from the log: each configured step inside the run, for the
    # measured and the true plant speed (the plant state is in a hil sim log)
    reader = LogReader(log)
    (config,) = list(reader.records("/hil/config"))
    last_t = max(r["plant_time_s"] for r in reader.records("/hil/cycle"))
    logged = schemas.config_from_log(config["config"])  # the logged form: pairs as objects
    steps = [t for t, _ in logged["setpoint"]["steps"] if t < last_t]
    assert len(steps) == 3
    assert found["rows"] == 2 * len(steps)
    assert len(found["images"]) == 4
    for img in found["images"]:
        assert img["complete"] and img["w"] > 0 and img["h"] > 0 and img["inline"], img
    assert found["external"] == []
