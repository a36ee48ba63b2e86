"""The claims table of ``scorpio paper``'s ``index.html`` in a real browser: headless
Chromium lays out the real page builder's output (:func:`paper.write_index`) at 1,024 px
wide, with a claim whose text and side names wrap over many lines, and a script in the
page writes each cell's ``getBoundingClientRect()`` into the DOM (``--dump-dom``). Every
value cell (A, B, A − B) must sit level with its metric cell — one table row per test,
so no wrap can move a value onto another metric's line — and the table must fit the
width.

Skipped, with the reason, where no Chromium is installed (CI installs
``chromium-headless-shell``).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from test_paper import small_results  # the small claims result of the table's tests

from scorpio.pipeline.analysis import claims as C
from scorpio.pipeline.analysis import paper

CHROMIUM = next((p for p in (shutil.which("chromium-headless-shell"),
                             "/usr/bin/chromium-headless-shell", shutil.which("chromium"),
                             shutil.which("chromium-browser"))
                 if p and Path(p).is_file()), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed "
                                "(chromium-headless-shell): the layout test needs a browser")

#: Written into the page: the rectangles of every claims-table row's cells, as JSON.
PROBE = """<pre id="probe"></pre><script>
const rows = [];
for (const tr of document.querySelectorAll("table.claims tr")) {
  const m = tr.querySelector("td.metric");
  if (!m) continue;
  const r = m.getBoundingClientRect();
  rows.push({metric: m.textContent, top: r.top, bottom: r.bottom,
             values: [...tr.querySelectorAll("td.value")].map(v => {
               const b = v.getBoundingClientRect();
               return {text: v.textContent, top: b.top, bottom: b.bottom,
                       lines: Math.round(b.height)}; })});
}
const t = document.querySelector("table.claims").getBoundingClientRect();
document.getElementById("probe").textContent = JSON.stringify(
  {rows: rows, table_right: t.right, viewport: window.innerWidth,
   scroll_width: document.documentElement.scrollWidth});
</script>"""


def _layout(page: Path, tmp: Path) -> dict:
    html = page.read_text()
    probe = tmp / "probe.html"
    probe.write_text(html.replace("</body>", PROBE + "</body>"))
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           f"--user-data-dir={tmp / 'profile'}", "--window-size=1024,900",
           "--run-all-compositor-stages-before-draw", "--dump-dom", probe.as_uri()]
    cp = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert cp.returncode == 0, cp.stderr[-2000:]
    m = re.search(r'<pre id="probe">(.*?)</pre>', cp.stdout, re.S)
    assert m and m.group(1), "the probe script did not run: " + cp.stdout[-500:]
    return json.loads(m.group(1).replace("&amp;", "&").replace("&lt;", "<")
                      .replace("&gt;", ">").replace("&quot;", '"'))


def test_claims_table_values_stay_level_with_their_metric_at_1024_px(tmp_path: Path):
    df = small_results()
    claims = C.evaluate_claims(df)
    # a claim whose text wraps over many lines, and a side with a long wrapping cell
    claims[0]["claim"] = " ".join([claims[0]["claim"]] * 4)
    t = claims[0]["tests"][0]
    t["a"] = {**t["a"], "failed": 2}  # "26.6 (2 failed)": a longer value cell
    out = tmp_path / "report"
    out.mkdir()
    page = paper.write_index(claims, df, out, {"code_version": "test"}, {}, {}, [], None)
    lay = _layout(page, tmp_path)
    n_tests = sum(len(c["tests"]) for c in claims)
    assert len(lay["rows"]) == n_tests  # one row per test
    for r in lay["rows"]:
        assert len(r["values"]) == 3, r
        for v in r["values"]:
            # each value's row top is its metric's row top (1 px: sub-pixel rounding)
            assert abs(v["top"] - r["top"]) < 1.0, (r["metric"], v)
            assert abs(v["bottom"] - r["bottom"]) < 1.0, (r["metric"], v)
    # the rows are in the order of the tests, stacked, none overlapping the next
    tops = [r["top"] for r in lay["rows"]]
    assert tops == sorted(tops) and len(set(tops)) == len(tops)
    # the first claim's long text spans its four rows (rowspan), not one row of its own
    c1 = lay["rows"][:len(claims[0]["tests"])]
    assert c1[0]["metric"].startswith("peak_pitch_rate")
    assert "deciding: peak_current saturated" in c1[1]["metric"]
    assert c1[1]["values"][0]["text"].startswith("anc: 13")
    # the table fits the 1,024 px window: nothing is cut or scrolled sideways
    assert lay["table_right"] <= lay["viewport"] and lay["scroll_width"] <= 1024
