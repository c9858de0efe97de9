"""How the client commands show jobs, robots and progress to a person: tables, summaries, a progress line.

Pure formatting of the API's documents (``piezod.client``'s TypedDicts), plus ``JobDisplay``,
the followed job's line on stderr.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from piezod.client import HealthOut, JobOut, JobSummaryOut, ProgressOut, RobotOut


def _point(p: Sequence[float] | None, digits: int = 3) -> str:
    return f"({p[0]:.{digits}f}, {p[1]:.{digits}f})" if p is not None else "-"


def _seconds(s: float | None) -> str:
    if s is None:
        return "-"
    if s < 60:
        return f"{s:.2f} s" if s < 10 else f"{s:.1f} s"
    minutes, rest = divmod(round(s), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{rest:02d}" if minutes >= 60 else f"{minutes}:{rest:02d} min"


def _local(t: float | None) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)) if t is not None else "-"


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 1] + "…"


def _done_total(progress: ProgressOut) -> str:
    total = progress["segments_total"]
    return f"{progress['segments_done']}/{total if total is not None else '?'}"


def format_summary(job: JobOut) -> str:
    """The final lines for a followed job: how it ended, how far it got, where the robot is, how long it took."""
    p, t = job["progress"], job["timings"]
    ran = f"ran {_seconds(t['running_s'])}" if t["started_at"] is not None else "never ran"
    if t["estimated_duration_s"] is not None:
        ran += f" (estimated {_seconds(t['estimated_duration_s'])})"
    return (
        f"job {job['id']} {job['state']}: {job['reason']}\n"
        f"segments {_done_total(p)} executed ({p['segments_sent']} sent), "
        f"estimated end {_point(p['estimated_position_um'])} µm, {ran}\n"
        f"{verdict_line(job)}" + (f"\n{line}" if (line := tracking_line(job)) else "")
    )


def tracking_line(job: JobSummaryOut) -> str:
    """'closed loop at 200 µm/s, 40 V: 173 re-plans (148 deviation, 21 switching point), 77 legs, ...' or ''."""
    t = job.get("tracking")
    if not t:
        return ""
    if t["mode"] == "open":
        return f"tracking: open loop, the plan as planned ({t.get('why') or 'as asked'})"
    rule = t.get("rule") or {}
    reasons = ", ".join(f"{n} {why}" for why, n in sorted((t.get("replans_by_reason") or {}).items()))
    slowed = f" (slowed from {rule['slowed_from_um_s']:.4g})" if rule.get("slowed_from_um_s") else ""
    latency = t.get("correction_latency_p50_s")
    head = (f"tracking: closed loop at {t.get('speed_um_s', 0):.4g} µm/s{slowed}, {t.get('amplitude_v', 0):g} V, "
            f"legs planned in ε − {rule.get('margin_um', 0):.3g} µm")  # fmt: skip
    if "replans" not in t:  # what it did is recorded when it ends (while it runs: GET /v1/events)
        return head
    return (
        f"{head}; {t['replans']} re-plans"
        + (f" ({reasons})" if reasons else "")
        + f", {t.get('legs_executed', 0)} legs executed"
        + (f", correction {1000 * latency:.1f} ms (median)" if latency is not None else "")
        + ("" if t.get("board_queue") == "truncate" else f"; board queue {t.get('board_queue')}")
    )


def verdict_line(job: JobSummaryOut) -> str:
    """'measured (tracker, 412 samples): in the tube, max deviation 0.083 µm (ε + 3σ = 0.16), ...' or why not."""
    q = job.get("quality")
    if job.get("curve", {}).get("kind") == "calibration":
        return f"measured: the calibration's moves, fitted (`piezod calibrations {job['robot']}` shows the result)"
    if q is None:
        if job["state"] in ("queued", "planning", "ready", "running", "paused"):
            return "measured: not yet"
        return "measured: no tracker samples, no verdict (the path is the estimate: dead reckoning)"
    limit = q["epsilon_um"] + 3 * q["noise_um"]
    verdict = "in the tube" if q["in_tube"] else "LEFT THE TUBE"
    return (
        f"measured ({q['source']}, {q['samples']} samples): {verdict}, max deviation {q['max_deviation_um']:.3g} µm "
        f"(ε + 3σ = {limit:.3g}), rms {q['rms_deviation_um']:.3g} µm, {100 * q['fraction_in_tube']:.1f} % of the "
        f"samples in the tube, {q['end_error_um']:.3g} µm from the goal at the end"
    )


def state_line(job: JobOut) -> str:
    return f"job {job['id']}: {job['state']}: {job['reason']}"


class JobDisplay:
    """The followed job on stderr: one line redrawn in place on a terminal, otherwise a line per state change."""

    def __init__(self, stream: TextIO, *, is_tty: bool | None = None, interval_s: float = 0.1) -> None:
        self.stream = stream
        self.is_tty = stream.isatty() if is_tty is None else is_tty
        self.interval_s = interval_s
        self._state: str | None = None
        self._drawn_at = -1e9
        self._shown = False

    def update(self, job: JobOut) -> None:
        changed = job["state"] != self._state
        self._state = job["state"]
        if not self.is_tty:
            if changed:
                self._write(state_line(job) + "\n")
            return
        now = time.monotonic()
        if changed or now - self._drawn_at >= self.interval_s:
            self._drawn_at = now
            self._write("\r" + progress_line(job, _columns(self.stream) - 1) + "\x1b[K")
            self._shown = True

    def note(self, text: str) -> None:
        """A line of its own; on a terminal, the progress line is drawn again below it at the next update."""
        self.clear()
        self._write(text + "\n")

    def clear(self) -> None:
        if self._shown:
            self._write("\r\x1b[K")
            self._shown = False
            self._drawn_at = -1e9

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()


def _columns(stream: TextIO) -> int:
    """The terminal's width where the line is drawn (shutil asks stdout's, which may be a file)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns or 100
    except (OSError, ValueError):
        return 100


def progress_line(job: JobOut, columns: int = 200) -> str:
    """'job 7 running [#####...] 1234/4583 26.9%  leg 1234  at (-12.300, 0.400) µm  ETA 4.9 s', fitted to
    ``columns``: the position goes first, then the leg and the bar; the counts and the ETA (with its unit) stay."""
    p, t, state = job["progress"], job["timings"], job["state"]
    head = f"job {job['id']} {state}"
    if state == "planning":
        fraction = p["planning_fraction"]
        return _clip(head + (f" {100 * fraction:5.1f}% of the curve" if fraction is not None else ""), columns)
    if state == "queued":
        return _clip(f"{head}: {job['reason']}", columns)
    total, done = p["segments_total"], p["segments_done"]
    if not total:
        return _clip(f"{head}: {job['reason']}", columns)
    fraction = min(done / total, 1.0)
    eta = _eta_s(done, total, t["estimated_duration_s"], t["running_s"])
    tail = f"  ETA {_seconds(eta)}" if eta is not None and state == "running" else ""
    counts = f"{done}/{total} {100 * fraction:5.1f}%"
    where = f"  leg {p['leg']}", f"  est. at {_point(p['estimated_position_um'])} µm"
    line = ""
    for bar, shown in ((20, 2), (10, 2), (10, 1), (10, 0), (0, 0)):
        filled = round(bar * fraction)
        gauge = f" [{'#' * filled}{'.' * (bar - filled)}]" if bar else ""
        line = f"{head}{gauge} {counts}{''.join(where[:shown])}{tail}"
        if len(line) <= columns:
            return line
    return _clip(line, columns)


def _eta_s(done: int, total: int, estimated_s: float | None, running_s: float | None) -> float | None:
    """What is left of the plan's estimated duration, by segments executed (pauses do not spoil it), else by rate."""
    if done >= total:
        return 0.0
    if estimated_s is not None:
        return estimated_s * (total - done) / total
    if running_s is not None and done > 0:
        return running_s * (total - done) / done
    return None


def format_jobs(jobs: Iterable[JobSummaryOut], total: int) -> str:
    rows = [
        (
            str(j["id"]),
            j["robot"],
            j["state"],
            _done_total(j["progress"]),
            _local(j["timings"]["created_at"]),
            _clip(j["reason"], 60),
        )
        for j in jobs
    ]
    if not rows:
        return "no jobs" if total == 0 else f"no jobs on this page ({total} in all)"
    header = ("id", "robot", "state", "done", "created", "reason")
    widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
    right = {0, 3}
    lines = [
        "  ".join(
            cell.rjust(w) if i in right else cell.ljust(w) for i, (cell, w) in enumerate(zip(r, widths, strict=True))
        ).rstrip()
        for r in (header, *rows)
    ]
    if total > len(rows):
        lines.append(f"({len(rows)} of {total} jobs; --limit to see more)")
    return "\n".join(lines)


def format_job(job: JobOut) -> str:
    p, t, r = job["progress"], job["timings"], job["request"]
    name = f" ({job['name']})" if job["name"] else ""
    settings = [f"ε {r.get('epsilon_um', 0.1):g} µm", f"start {r.get('start', 'lower')}"]
    settings += [f"{label} {r[key]:g}" for key, label in _SETTINGS if r.get(key) is not None]
    lines = [
        f"job {job['id']}{name} on {job['robot']}: {job['state']}",
        f"reason:    {job['reason']}",
        f"curve:     {job['curve']['description']}",
        f"settings:  {', '.join(settings)}",
        f"progress:  {_done_total(p)} segments executed ({p['segments_sent']} sent, {p['segments_acked']} acknowledged)"
        f", leg {p['leg']}, estimated at {_point(p['estimated_position_um'])} µm",
        f"verdict:   {verdict_line(job)}",
        f"tracking:  {tracking_line(job).removeprefix('tracking: ') or 'not yet'}",
        f"created:   {_local(t['created_at'])}, started {_local(t['started_at'])}, finished {_local(t['finished_at'])}",
        f"duration:  {_seconds(t['running_s'])} running (estimated {_seconds(t['estimated_duration_s'])})",
    ]
    plan = job["plan"]
    if plan:
        lines.append(
            f"plan:      {plan.get('status')}: {plan.get('reason')}; n = {plan.get('switching_points')} legs, "
            f"{plan.get('length_um', 0):.6g} µm, {plan.get('segments')} segments, "
            f"from {_point(plan.get('start_um'))} to {_point(plan.get('expected_end_um'))} µm"
        )
        if plan.get("drives", "single") != "single":
            lines.append(
                f"drives:    {plan['drives']}: {plan.get('pair_legs', 0)} of the legs drive two sectors at once"
            )
        if plan.get("short_leg_count"):
            lines.append(f"warning:   {plan['short_leg_count']} legs are shorter than the shortest segment")
    else:
        lines.append("plan:      not planned yet")
    return "\n".join(lines)


_SETTINGS = (
    ("step_um", "s"),
    ("alpha_deg", "α"),
    ("sectors", "m"),
    ("amplitude_v", "amplitude V"),
    ("frequency_hz", "frequency Hz"),
)


def format_status(url: str, health: HealthOut, robots: Sequence[RobotOut]) -> str:
    status = health["status"]
    lines = [f"piezod {health['version']} at {url}: {status if status == 'ok' else status.upper()}"]
    if health["database"] != "ok":
        lines.append(f"database: {health['database']}")
    header = ("robot", "link", "connected", "board", "estopped", "queue", "measured µm", "estimated µm", "job", "tx/rx",
              "retx", "rtt")  # fmt: skip
    rows = []
    for r in robots:
        s = r["link_stats"]
        rows.append(
            (
                r["name"],
                r["link"],
                "yes" if r["connected"] else "NO",
                r["board_state"] or "-",
                "YES" if r["estopped"] else "no",
                "-" if r["queue_depth"] is None else str(r["queue_depth"]),
                _measured(r),
                _point((r["position"]["estimated"]["x_um"], r["position"]["estimated"]["y_um"])),
                "-" if r["current_job"] is None else str(r["current_job"]),
                f"{s['frames_sent']}/{s['frames_received']}",
                str(s["retransmissions"]),
                "-" if s["rtt_ms"] is None else f"{s['rtt_ms']:.1f} ms",
            )
        )
    widths = [max(len(row[i]) for row in (header, *rows)) for i in range(len(header))]
    lines.extend("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in (header, *rows))
    for r in robots:
        s = r["link_stats"]
        errors = {"timeouts": s["timeouts"], "NACKs": s["nacks"], "CRC errors": s["crc_errors"]}
        errors |= {"decode errors": s["decode_errors"], "garbled lines": s["garbled"], "reconnects": s["reconnects"]}
        counted = ", ".join(f"{n} {name}" for name, n in errors.items() if n)
        if r["problem"] or counted:
            lines.append(f"{r['name']}: {'; '.join(x for x in (r['problem'], counted) if x)}")
        if r["estopped"]:
            lines.append(f"{r['name']}: estopped; `piezod clear-fault {r['name']}` releases it")
        if r["queue"] in ("held", "waiting"):
            lines.append(queue_line(r))
        tracker = r["tracker"]
        if tracker is not None and (tracker["problem"] or tracker["stale"] or tracker["bad_lines"]):
            bad = ", ".join(f"{n} {kind.replace('_', ' ')}" for kind, n in tracker["bad_lines"].items())
            said = tracker["problem"] or ("stale: nothing current" if tracker["stale"] else "")
            lines.append(f"{r['name']}: tracker {tracker['source']}: {'; '.join(x for x in (said, bad) if x)}")
    if not robots:
        lines.append("no robots")
    return "\n".join(lines)


def _measured(robot: RobotOut) -> str:
    """The measured position, '(stale 3.2 s)' when old, '-' without a tracker or before its first measurement."""
    measured = robot["position"]["measured"]
    if measured is None:
        return "-" if robot["tracker"] is None else "none yet"
    text = _point((measured["x_um"], measured["y_um"]))
    return text + (f" (stale {measured['age_ms'] / 1000:.1f} s)" if measured["stale"] else "")


def zero_line(robot: RobotOut) -> str:
    origin = robot["tracker"]["frame"]["origin_um"] if robot["tracker"] is not None else None
    return (
        f"{robot['name']}: where it is measured now is the origin (0, 0) of its job frame "
        f"(the tracker's {_point(origin)} µm, stored)"
    )


def queue_line(robot: RobotOut) -> str:
    """'stage: queue held (ESTOP by the user); job 12 would start next: `piezod queue resume stage`'."""
    name, queue = robot["name"], robot["queue"]
    line = f"{name}: queue {queue}" + (f" ({robot['queue_reason']})" if robot["queue_reason"] else "")
    if robot["next_job"] is not None:
        line += f"; job {robot['next_job']} would start next"
    if queue == "held":
        line += f": `piezod queue resume {name}` runs it again"
    return line


def format_calibration(robot: RobotOut) -> str:
    """The calibration in force: where it came from, and each sector's direction and speed (± where measured)."""
    c = robot["calibration"]
    source = c["source"] if c["source"] == "configuration" else f"measured by job {c['measured_by_job']}"
    lines = [f"{robot['name']}: calibration in force: {source}"]
    for j in range(c["sectors"]):
        direction, speed = c["sector_angles_deg"][j], c["speed_um_s"][j]
        dsig = f" ± {c['direction_sigma_deg'][j]:.2f}" if c["direction_sigma_deg"] else ""
        ssig = f" ± {c['speed_sigma_um_s'][j]:.1f}" if c["speed_sigma_um_s"] else ""
        lines.append(f"  sector {j + 1}: {direction:7.2f}°{dsig}, {speed:.1f}{ssig} µm/s at the reference excitation")
    gains, biases = c.get("pair_gain"), c.get("pair_bias_deg")
    m = c["sectors"]
    if gains is None or biases is None:
        lines.append("  pairs: not calibrated (two sectors' velocities are taken to add up)")
    else:
        fits = {f["sector"]: f for f in c.get("pair_fit") or []}
        low, high = c.get("pair_ratio_range", [0.25, 4.0])
        for j in range(m):
            fit = fits.get(j + 1)
            how = f", fits its moves to {fit['direction_residual_rms_deg']:.2f}° rms" if fit else ""
            lines.append(f"  sectors {j + 1}+{(j + 1) % m + 1}: κ {gains[j]:.3f}, β {biases[j]:+.2f}°{how}")
        lines.append(f"  steered between ratios {low:g} and {high:g} of the two amplitudes")
    return "\n".join(lines)


def format_calibrations(history: dict[str, Any]) -> str:
    rows = history["calibrations"]
    if not rows:
        return f"{history['robot']}: no measured calibration (the configuration's is in force)"
    lines = []
    for c in rows:
        sectors = ", ".join(
            f"{d:.2f}° {v:.1f} µm/s" for d, v in zip(c["directions_deg"], c["speeds_um_s"], strict=True)
        )
        mark = "in force" if c["active"] else "        "
        lines.append(f"{c['id']:>4}  {_local(c['at'])}  job {c['job']}  {mark}  {sectors}")
    return "\n".join(lines)
