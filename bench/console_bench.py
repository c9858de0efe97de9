"""The web console under load, in chromium: live updates, drawing and memory while jobs stream at full bus speed.

    .venv/bin/python bench/console_bench.py                # both parts (about 2 minutes)
    .venv/bin/python bench/console_bench.py --million      # and a job of 10⁶ segments watched to its end (~6 min)
    .venv/bin/python bench/console_bench.py --markdown     # the README's table

As in the lab: `piezod serve` in one process, the board of robot "stage" in another (`piezod emulate` behind
an slcan adapter on a pty: a saturated 1 Mbit/s CAN bus carries about 7 000 segments a second), and the page in
Debian's chromium (headless, software rendering: no GPU, a lab PC's worst case), driven by Playwright.

**live**: a job of about 10⁵ legs (y = sin x over ±1800 µm, ε = 0.02 µm, one segment each) streams while the
page shows it on #/live. Measured in the page: the progress events it receives a second, how late each arrives
(the page's clock against the event's time: one machine, one clock), how long each frame takes to draw, the
main thread's long tasks (> 50 ms), the JavaScript heap at the start and at the end.

**zoom**: the same plan on #/jobs/ID: the overview's size and request time, its frame time, then zoomed in to a
view 0.6 µm wide (a few legs; the window asked for at the screen's resolution), its request time and frame time.

**million** (``--million``): a job of about 10⁶ segments (legs of about 15 µm in segments of at most 100 µs)
streams at the bus's rate, the page on #/live all along; its heap and its live path's length every 15 s.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
from playwright.sync_api import Page, sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the tests' process helpers
from tests.processes import Server, board, slcan_robot

NODE = 5
SPEED_UM_S = 2000.0  # legs of about 0.07 µm: 35 µs each, faster than the bus carries them
ZIGZAG = {"kind": "function", "expr": "sin(x)", "x_start": -1800.0, "x_end": 1800.0}
FINISHED = {"completed", "cancelled", "estopped", "failed", "interrupted"}


def config(pty: str, *, max_duration_us: int | None = None) -> str:
    limit = f"max_duration_us = {max_duration_us}\n" if max_duration_us else ""  # in [robot.calibration]
    return "[daemon]\nmax_plan_legs = 1000000\n" + slcan_robot(pty, node=NODE, speed_um_s=SPEED_UM_S) + limit


@contextmanager
def lab(work: Path, **calibration: Any) -> Iterator[Server]:
    with board(work / "board.log", (0.0, 0.0), node=NODE, speed_um_s=SPEED_UM_S) as pty:
        path = work / "piezod.toml"
        path.write_text(config(pty, **calibration), encoding="utf-8")
        server = Server(path, work / "state")
        try:
            yield server
        finally:
            server.stop()


def wait_state(http: httpx.Client, job_id: int, states: set[str], timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job: dict[str, Any] = http.get(f"/v1/jobs/{job_id}").json()
        if job["state"] in states or time.monotonic() > deadline:
            return job
        time.sleep(0.05)


INSTRUMENT = """() => {
    window.bench = {lags: [], arrivals: [], longTasks: 0, started: Date.now()};
    new PerformanceObserver((list) => { window.bench.longTasks += list.getEntries().length; })
        .observe({type: "longtask", buffered: false});
    const live = window.piezod.views.live;
    const original = live.onProgress.bind(live);
    live.onProgress = (event) => {
        if (event.job === live.jobId) {
            window.bench.lags.push(Date.now() - 1000 * event.at);
            window.bench.arrivals.push(Date.now());
        }
        original(event);
    };
    live.plot.frameMs.length = 0;
}"""

COLLECT = """() => ({
    lags: window.bench.lags, arrivals: window.bench.arrivals, longTasks: window.bench.longTasks,
    frames: window.piezod.views.live.plot.frameMs,
    events: window.piezod.views.live.events, heap: performance.memory.usedJSHeapSize,
    measured: window.piezod.views.live.plot.measured?.length ?? 0,
    estimated: window.piezod.views.live.plot.estimated?.length ?? 0,
})"""


#: how long the plot takes to draw, 20 times over (in the page)
DRAW_20 = """() => { const p = %s; const t = [];
    for (let i = 0; i < 20; i++) { const s = performance.now(); p.draw(); t.push(performance.now() - s); }
    return t; }"""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))] if ordered else float("nan")


def events_per_s(arrivals_ms: list[float]) -> float:
    """The rate between the first event and the last (the job's start and end have none)."""
    span_s = (arrivals_ms[-1] - arrivals_ms[0]) / 1000 if len(arrivals_ms) > 1 else 0.0
    return (len(arrivals_ms) - 1) / span_s if span_s > 0 else float("nan")


def heap_mb(page: Page) -> float:
    return float(page.evaluate("() => performance.memory.usedJSHeapSize")) / 1e6


def live_part(page: Page, server: Server) -> dict[str, Any]:
    page.goto(f"{server.url}/#/live")
    page.wait_for_function("() => window.piezod !== undefined")
    page.wait_for_timeout(1000)
    page.evaluate(INSTRUMENT)
    heap_before = heap_mb(page)
    answer = server.http.post("/v1/jobs", json={"robot": "stage", "curve": ZIGZAG, "epsilon_um": 0.02,
                                               "tracking": "open"})  # fmt: skip
    job_id = answer.json()["id"]
    job = wait_state(server.http, job_id, FINISHED, 300)
    page.wait_for_timeout(1500)
    seen = page.evaluate(COLLECT)
    running_s = job["timings"]["running_s"] or float("nan")
    return {
        "job": job_id, "state": job["state"], "segments": job["progress"]["segments_done"],
        "segments_per_s": job["progress"]["segments_done"] / running_s, "running_s": running_s,
        "events_per_s": events_per_s(seen["arrivals"]), "lag_ms": seen["lags"], "frames_ms": seen["frames"],
        "long_tasks": seen["longTasks"], "heap_before_mb": heap_before, "heap_after_mb": seen["heap"] / 1e6,
        "path_points": seen["estimated"] + seen["measured"],
    }  # fmt: skip


def zoom_part(page: Page, server: Server, job_id: int) -> dict[str, Any]:
    started = time.perf_counter()
    overview = server.http.get(f"/v1/jobs/{job_id}/geometry", params={"max_points": 20000})
    overview_s = time.perf_counter() - started
    page.goto(f"{server.url}/#/jobs/{job_id}")
    page.wait_for_function("() => window.piezod.views.job.plot.geometry !== null")
    page.wait_for_timeout(500)
    plot = "window.piezod.views.job.plot"
    overview_frames = page.evaluate(DRAW_20 % plot)
    box = page.locator("#job-plot canvas").bounding_box()
    assert box is not None
    asked: list[float] = []
    page.on("requestfinished", lambda r: asked.append(r.timing["responseEnd"]) if "x_min=" in r.url else None)
    while page.evaluate(f"() => {{ const w = {plot}.window(); return w.x_max - w.x_min; }}") > 0.6:  # ~10 legs
        x, y = page.evaluate(f"() => {plot}.toScreen(Math.PI / 2, 1)")  # the top of a wave: legs zigzag
        page.mouse.move(box["x"] + x, box["y"] + y)
        page.mouse.wheel(0, -200)
        page.wait_for_timeout(30)
    shown = "p.detail && p._shownGeometry(p.window()) === p.detail"
    page.wait_for_function(f"() => {{ const p = {plot}; return {shown}; }}")
    detail = page.evaluate(
        f"() => {{ const p = {plot}, w = p.window(); return {{width: w.x_max - w.x_min, "
        "legs: p.detail.legs.reduce((n, r) => n + r.sectors.length, 0)}; }"
    )
    window = page.evaluate(f"() => {plot}.window()")
    started = time.perf_counter()
    server.http.get(f"/v1/jobs/{job_id}/geometry", params={**window, "max_points": 3500})
    window_s = time.perf_counter() - started
    zoomed_frames = page.evaluate(DRAW_20 % plot)
    return {
        "legs": overview.json()["legs_total"], "overview_bytes": len(overview.content), "overview_s": overview_s,
        "overview_frames_ms": overview_frames, "window_s": window_s, "zoomed_frames_ms": zoomed_frames,
        "zoomed_width_um": detail["width"], "zoomed_legs": detail["legs"],
    }  # fmt: skip


def million_part(page: Page, server: Server) -> dict[str, Any]:
    curve = {"kind": "function", "expr": "100*sin(x/100)", "x_start": -50000.0, "x_end": 50000.0}
    body = {"robot": "stage", "curve": curve, "epsilon_um": 5.0, "tracking": "open"}
    plan = server.http.post("/v1/plan", json=body, params={"legs": "false"}, timeout=120).json()
    page.goto(f"{server.url}/#/live")
    page.wait_for_function("() => window.piezod !== undefined")
    page.wait_for_timeout(1000)
    page.evaluate(INSTRUMENT)
    heaps, kept = [heap_mb(page)], []
    job_id = server.http.post("/v1/jobs", json=body, timeout=120).json()["id"]
    deadline = time.monotonic() + 1800
    while (job := server.http.get(f"/v1/jobs/{job_id}").json())["state"] not in FINISHED:
        time.sleep(15)
        heaps.append(heap_mb(page))
        kept.append(page.evaluate("() => window.piezod.views.live.plot.estimated?.length ?? 0"))
        if time.monotonic() > deadline:
            break
    page.wait_for_timeout(1500)
    seen = page.evaluate(COLLECT)
    heaps.append(seen["heap"] / 1e6)
    return {
        "segments": job["progress"]["segments_done"], "planned_segments": plan["segments"], "state": job["state"],
        "running_s": job["timings"]["running_s"], "heaps_mb": heaps, "path_points": kept,
        "events": seen["events"], "lag_ms": seen["lags"], "arrivals": seen["arrivals"], "frames_ms": seen["frames"],
        "long_tasks": seen["longTasks"],
    }  # fmt: skip


def report(results: dict[str, dict[str, Any]], markdown: bool) -> None:
    rows: list[tuple[str, str]] = []
    live = results["live"]
    rows += [
        ("live: job streamed", f"{live['segments']} segments in {live['running_s']:.1f} s "
                               f"({live['segments_per_s']:.0f} segments/s), {live['state']}"),
        ("live: progress events received by the page", f"{live['events_per_s']:.2f} a second"),
        ("live: event lag (page clock − event time)", f"p50 {percentile(live['lag_ms'], 0.5):.1f} ms, "
         f"p99 {percentile(live['lag_ms'], 0.99):.1f} ms, max {max(live['lag_ms']):.1f} ms"),
        ("live: frame draw", f"p50 {percentile(live['frames_ms'], 0.5):.1f} ms, "
         f"p99 {percentile(live['frames_ms'], 0.99):.1f} ms over {len(live['frames_ms'])} frames"),
        ("live: long tasks (> 50 ms) on the page", str(live["long_tasks"])),
        ("live: JS heap before → after", f"{live['heap_before_mb']:.1f} → {live['heap_after_mb']:.1f} MB"),
    ]  # fmt: skip
    zoom = results["zoom"]
    rows += [
        ("zoom: overview of the plan", f"{zoom['legs']} legs: {zoom['overview_bytes'] / 1e6:.2f} MB of JSON in "
         f"{1000 * zoom['overview_s']:.0f} ms; frame p50 {percentile(zoom['overview_frames_ms'], 0.5):.1f} ms"),
        ("zoom: a window of a few legs", f"{zoom['zoomed_width_um']:.3f} µm wide, {zoom['zoomed_legs']} legs drawn: "
         f"asked in {1000 * zoom['window_s']:.0f} ms; frame p50 {percentile(zoom['zoomed_frames_ms'], 0.5):.1f} ms"),
    ]  # fmt: skip
    if "million" in results:
        m = results["million"]
        heaps = ", ".join(f"{h:.0f}" for h in m["heaps_mb"])
        rows += [
            ("million: job streamed", f"{m['segments']} of {m['planned_segments']} segments in "
             f"{m['running_s']:.0f} s, {m['state']}"),
            ("million: JS heap every 15 s", f"{heaps} MB"),
            ("million: live path kept, every 15 s", f"{', '.join(map(str, m['path_points']))} points (at most 50 000)"),
            ("million: progress events, their lag", f"{events_per_s(m['arrivals']):.2f} a second; "
             f"p99 {percentile(m['lag_ms'], 0.99):.1f} ms late; long tasks (> 50 ms) {m['long_tasks']}"),
        ]  # fmt: skip
    if markdown:
        print("| measured | result |\n|---|---|")
        for what, result in rows:
            print(f"| {what} | {result} |")
    else:
        width = max(len(w) for w, _ in rows)
        for what, result in rows:
            print(f"{what:<{width}}  {result}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--million", action="store_true", help="also watch a job of 10⁶ segments (~6 minutes)")
    parser.add_argument("--markdown", action="store_true")
    parser.add_argument("--json", type=Path, help="write every number measured here")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("needs Debian's chromium: apt install chromium")
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=chromium, args=["--no-sandbox", "--enable-precise-memory-info"]
        )
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        with lab(Path(tmp) / "live") as server:
            results["live"] = live_part(page, server)
            results["zoom"] = zoom_part(page, server, results["live"]["job"])
        if args.million:
            with lab(Path(tmp) / "million", max_duration_us=100) as server:
                results["million"] = million_part(page, server)
        browser.close()
    report(results, args.markdown)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
