"""The operator view on a 300-zone, 2000-bin machine: scan-to-display latency and the heat map's render time.

A twin (300 zones, 2000 bins, the decentralised M-PADRC runtime on it, a scan
every ``20 s / --factor`` of wall time), the runtime's control server, the view
(``heatmap_scans = 200``, ``heatmap_max_bins = 2000``: every bin a column, no
block averaging) and the page in headless Chromium (Playwright, Debian's
``/usr/bin/chromium``), all on 127.0.0.1. It prints

* **latency**: wall time from a scan being on the runtime's server
  (``Runtime._publish`` done) to the page having drawn it (profile,
  actuators, heat map, trends and header, after the next animation frame),
  p50 / p90 / max over ``--scans`` scans; the view's own poll interval
  (``--poll``) is part of it;
* **render**: a full redraw (``Plotly.newPlot``) of the 200-scan x 2000-bin
  heat map the page's way (the rows painted into a canvas laid over plotly's
  axes) and, for comparison, as a plotly ``heatmap`` trace, median and max
  of 5; and the page's per-scan update time (all charts) with that map;
* the size of the binary body a page receives per scan, against the same
  data as JSON text.

Targets: latency < 1 s, heat map render < 1 s.

Run::

    python3 benchmarks/bench_view.py [--scans 30] [--factor 100] [--poll 0.05]

A benchmark, not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import logging
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "tests")]
logging.getLogger("asyncua").setLevel(logging.ERROR)

import numpy as np  # noqa: E402

from view_support import Machine, launch_chromium  # noqa: E402

WIDE = {"machine": {"n_zones": 300, "n_bins": 2000, "zone_width_mm": 30.0, "edge_shrinkage_ratio": 2.0}}


def _until(page, js: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not page.evaluate(js):
        if time.monotonic() > end:
            raise TimeoutError(js)
        page.wait_for_timeout(20)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=30, help="scans over which the latency is measured")
    ap.add_argument("--factor", type=float, default=100.0, help="the twin's time factor (20 s scans)")
    ap.add_argument("--poll", type=float, default=0.05, help="the view's poll interval, s")
    a = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="bench-view-"))
    m = Machine(tmp, factor=a.factor, process=WIDE,
                view={"heatmap_scans": 200, "heatmap_max_bins": 2000, "poll_interval": a.poll}).start()
    try:
        with sync_playwright() as pw:
            browser = launch_chromium(pw)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(m.url)
            _until(page, "() => !!(window.papercd.ready && window.papercd.state.seq !== null)", 120)
            first = page.evaluate("() => window.papercd.state.seq")
            _until(page, f"() => window.papercd.state.seq >= {first + a.scans}", 60 + a.scans * 40 / a.factor)
            shown = page.evaluate("() => window.papercd.shown")
            lat = [shown[str(s)] / 1000.0 - m.published[s] for s in range(first + 1, first + a.scans + 1)
                   if str(s) in shown and s in m.published]
            # fill the heat map to its 200 scans, then time full redraws of it
            _until(page, "() => !!(window.papercd.heat && window.papercd.heat.rows >= 200)",
                   60 + 400 * 20 / a.factor)
            # the page's way (the rows painted into a canvas over plotly's axes, drawn from scratch) against a
            # plotly heatmap trace of the same rows (a full newPlot into a div of the heat map's size), 5 times
            redraw = page.evaluate("""async () => {
                const P = window.papercd, z = P.heatData(), src = document.getElementById('heatmap');
                const frame = () => new Promise((r) => requestAnimationFrame(() => r()));
                const box = document.createElement('div');
                box.style.cssText = `position:fixed;left:0;top:0;width:${src.clientWidth}px;height:${src.clientHeight}px`;
                document.body.appendChild(box);
                const time = async (make) => {
                    const out = [];
                    for (let i = 0; i < 5; i++) {
                        Plotly.purge(box);
                        const t0 = performance.now();
                        await Plotly.newPlot(box, make(), {margin: {l: 60, r: 10, t: 34, b: 40}});
                        await frame();
                        out.push(performance.now() - t0);
                    }
                    return out;
                };
                const heatmap = await time(() => [{type: 'heatmap', z: z.map((r) => Array.from(r)),
                                                   zmin: -P.heat.zr, zmax: P.heat.zr}]);
                const page = [];
                for (let i = 0; i < 5; i++) {
                    Plotly.purge(src);
                    const t0 = performance.now();
                    await P.drawHeatmap();
                    await frame();
                    page.push(performance.now() - t0);
                }
                const image = page;
                box.remove();
                return {image, heatmap, rows: z.length, cols: z[0].length};
            }""")
            renders = page.evaluate("() => window.papercd.renders.filter((r) => r.heatRows >= 200).map((r) => r.ms)")
            browser.close()
        seq = max(m.published)
        with urllib.request.urlopen(f"{m.url}api/live?seq={seq - 1}", timeout=30) as r:
            body = r.read()
        from papercd.view.data import unpack

        head, arrays = unpack(body)
        shapes = {k: list(v.shape) for k, v in arrays.items()}
        as_json = len(json.dumps({**head, **{k: np.asarray(v, dtype=float).tolist() for k, v in arrays.items()}}))
    finally:
        m.stop()
    print(f"machine: 300 zones x 2000 bins, a 20 s scan every {20 / a.factor:.2f} s of wall time, "
          f"view poll {a.poll} s")
    if lat:
        q = np.percentile(lat, [50, 90])
        print(f"scan -> display latency over {len(lat)} scans: p50 {q[0] * 1e3:.0f} ms, p90 {q[1] * 1e3:.0f} ms, "
              f"max {max(lat) * 1e3:.0f} ms (target < 1000 ms)")
    med = {k: statistics.median(redraw[k]) for k in ("image", "heatmap")}
    print(f"heat map {redraw['rows']} scans x {redraw['cols']} bins, full redraw (median, max of 5): "
          f"the page's canvas {med['image']:.0f} ms, {max(redraw['image']):.0f} ms (target < 1000 ms); "
          f"a plotly heatmap trace {med['heatmap']:.0f} ms, {max(redraw['heatmap']):.0f} ms "
          f"({med['heatmap'] / med['image']:.1f}x the canvas)")
    if renders:
        print(f"per-scan page update with that map (all charts): median {statistics.median(renders):.0f} ms, "
              f"max {max(renders):.0f} ms over {len(renders)} updates")
    print(f"one scan's body: {len(body) / 1e3:.1f} kB binary vs {as_json / 1e3:.1f} kB as JSON "
          f"({as_json / len(body):.1f}x; arrays {shapes})")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
