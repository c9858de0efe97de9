// The live job: its curve, tube and legs, the robot's path growing from GET /v1/events, re-plans, progress,
// ETA, deviation now and worst so far; pause, resume, cancel. Without a job asked for (#/live), it shows the
// job running now, and moves on to the next one that starts.

import { api } from "./api.js";
import { available, wireJobButtons } from "./dialogs.js";
import { clock, el, facts, number, percent, point, seconds, stateClass, um } from "./format.js";
import { BoundedPath, distanceToPolylines } from "./paths.js";
import { PathPlot } from "./plot.js";

const FINISHED = ["completed", "cancelled", "estopped", "failed", "interrupted"];
export const OVERVIEW_POINTS = 20000;
export const TRACE_POINTS = 20000;

/** GET .../geometry for a window of a job: what a plot asks for at its zoom. */
export function detailFetcher(jobId) {
  return (w, maxPoints) => api.get(`/v1/jobs/${jobId()}/geometry?x_min=${w.x_min}&y_min=${w.y_min}`
    + `&x_max=${w.x_max}&y_max=${w.y_max}&max_points=${maxPoints}`);
}

/** A job's whole picture: overview geometry, the trace so far, its re-plans; drawn on `plot`. */
export async function loadPicture(plot, job) {
  const paths = { measured: null, estimated: null };
  const calibration = job.request.calibration !== null && job.request.calibration !== undefined;
  const [geometry, trace, replans] = await Promise.all([
    calibration ? null : api.get(`/v1/jobs/${job.id}/geometry?max_points=${OVERVIEW_POINTS}`),
    api.get(`/v1/jobs/${job.id}/trace?max_samples=${TRACE_POINTS}`),
    job.tracking?.mode === "closed" ? api.get(`/v1/jobs/${job.id}/replans?limit=10000`) : null,
  ]);
  plot.setPlanFaint(job.tracking?.mode === "closed");
  if (geometry) plot.setGeometry(geometry);
  const path = new BoundedPath();
  path.extend(trace.samples, 1, 2);
  if (trace.source === "estimate") paths.estimated = path;
  else paths.measured = path;
  plot.setPaths(paths);
  plot.setReplans(replans ? replans.replans.map((r) => r.from_um) : []);
  if (path.last) plot.setRobot(path.last, trace.source === "estimate" ? "estimated" : "measured");
  if (!geometry) plot.fit();
  return { geometry, trace, path, paths };
}

export class LiveView {
  constructor(state) {
    this.state = state;
    this.jobId = null;
    this.auto = true; // follows whatever job runs
    this.job = null;
    this.picture = null;
    this.progress = null;
    this.worst = null;
    this.deviation = null;
    this.events = 0; // progress events of this job received (for the benchmark)
    this.plot = new PathPlot(document.getElementById("live-plot"), { fetchDetail: detailFetcher(() => this.jobId) });
    this.facts = document.getElementById("live-facts");
    this.bar = document.getElementById("live-bar");
    this.error = (text) => { document.getElementById("live-error").textContent = text; };
    const follow = document.getElementById("live-follow");
    follow.addEventListener("change", () => this.plot.setFollow(follow.checked));
    this.plot.onFollowChange = (on) => { follow.checked = on; };
    document.getElementById("live-fit").addEventListener("click", () => {
      this.plot.setFollow(false);
      this.plot.fit();
      this.plot._considerDetail();
    });
    document.getElementById("live-pick").addEventListener("change", (e) => {
      location.hash = e.target.value ? `#/live/${e.target.value}` : "#/live";
    });
    const buttons = ["pause", "resume", "cancel"].map((b) => [b, document.getElementById(`live-${b}`)]);
    wireJobButtons(Object.fromEntries(buttons), () => this.jobId, (job) => this.shown(job), this.error);
    setInterval(() => { if (this.visible) this.render(); }, 1000); // the ETA and ages move on between events
  }

  get visible() {
    return !document.getElementById("view-live").hidden;
  }

  async show(id) {
    this.auto = id === null;
    this.fillPicker();
    if (Number.isNaN(id)) {
      this.jobId = null;
      this.empty();
      document.getElementById("live-title").textContent = "No such job";
      this.error(`"${decodeURIComponent(location.hash.split("/")[2] || "")}" is not a job number: pick one above.`);
      return;
    }
    if (id !== null) {
      if (id !== this.jobId) await this.load(id);
      return;
    }
    const running = this.state.robots.find((r) => r.current_job)?.current_job;
    if (running) {
      if (running !== this.jobId) await this.load(running);
      return;
    }
    if (this.jobId !== null) return; // keep showing the last one
    try {
      const latest = await api.get("/v1/jobs?limit=1");
      if (latest.jobs.length) await this.load(latest.jobs[0].id);
      else this.empty();
    } catch (err) {
      this.error(err.detail || String(err));
    }
  }

  hide() {}

  accessChanged() {
    this.render();
  }

  resync() {
    if (this.jobId !== null) this.load(this.jobId);
  }

  empty() {
    document.getElementById("live-empty").hidden = false;
    this.plot.clear();
    this.facts.replaceChildren();
    for (const b of ["pause", "resume", "cancel"]) available(document.getElementById(`live-${b}`), false, "no job");
  }

  async fillPicker() {
    const pick = document.getElementById("live-pick");
    try {
      const answer = await api.get("/v1/jobs?limit=20");
      const options = [el("option", { value: "" }, "the job running now")];
      for (const j of answer.jobs) {
        options.push(el("option", { value: String(j.id), selected: !this.auto && j.id === this.jobId },
          `#${j.id} ${j.name || j.curve.description} (${j.state})`));
      }
      pick.replaceChildren(...options);
    } catch {
      // the picker stays as it was
    }
  }

  async load(id) {
    this.jobId = id;
    this.job = null;
    this.progress = null;
    this.worst = null;
    this.deviation = null;
    this.events = 0;
    this.plot.clear();
    this.facts.replaceChildren();
    this.bar.style.width = "0";
    for (const b of ["pause", "resume", "cancel"]) available(document.getElementById(`live-${b}`), false, "loading");
    document.getElementById("live-title").textContent = `Job #${id}`;
    document.getElementById("live-empty").hidden = true;
    document.getElementById("live-detail").href = `#/jobs/${id}`;
    this.error("");
    try {
      const job = await api.get(`/v1/jobs/${id}`);
      if (this.jobId !== id) return;
      this.job = job;
      this.render();
      this.picture = await loadPicture(this.plot, job);
      if (this.jobId !== id) return;
      if (this.picture.trace.quality) this.worst = this.picture.trace.quality.max_deviation_um;
      else this.worst = this.maxDeviation(this.picture.trace.samples);
      this.render();
    } catch (err) {
      if (this.jobId !== id) return;
      if (err.status === 404) document.getElementById("live-title").textContent = `No job #${id}`;
      this.error(err.detail || String(err));
    }
  }

  /** The largest distance of these samples from the curve as drawn (an approximation: the overview's points). */
  maxDeviation(samples) {
    const curve = this.picture?.geometry?.curve;
    if (!curve || !samples.length || this.picture.trace.source === "estimate") return null;
    const step = Math.max(1, Math.floor(samples.length / 200)); // each is measured against every drawn point
    let worst = 0;
    for (let i = 0; i < samples.length; i += step) {
      worst = Math.max(worst, distanceToPolylines(curve.map((r) => r.centre_um), samples[i][1], samples[i][2]));
    }
    return worst;
  }

  shown(job) {
    if (job.id === this.jobId) {
      this.job = job;
      this.render();
    }
  }

  onJob(event) {
    if (event.job === this.jobId) {
      if (FINISHED.includes(event.state)) this.afterFinish(event.job);
      else this.refresh(event.job);
    } else if (this.auto && event.state === "running" && this.visible) {
      this.load(event.job);
    }
    clearTimeout(this._picker); // a burst of transitions: one listing
    this._picker = setTimeout(() => this.fillPicker(), 500);
  }

  /** The job's record again (its timings and tracking change with its state). */
  async refresh(id) {
    try {
      const job = await api.get(`/v1/jobs/${id}`);
      if (this.jobId !== id || FINISHED.includes(this.job?.state)) return;
      this.job = job;
      this.plot.setPlanFaint(job.tracking?.mode === "closed");
      this.render();
    } catch (err) {
      this.error(err.detail || String(err));
    }
  }

  async afterFinish(id) {
    try { // the record as stored (the verdict on the measured path), and the whole trace
      await new Promise((resolve) => setTimeout(resolve, 300));
      const job = await api.get(`/v1/jobs/${id}`);
      if (this.jobId !== id) return;
      this.job = job;
      this.progress = null; // the record's count from now on (a closed loop's total was an estimate)
      this.picture = await loadPicture(this.plot, job);
      if (job.quality) this.worst = job.quality.max_deviation_um;
      this.render();
    } catch (err) {
      this.error(err.detail || String(err));
    }
  }

  onProgress(event) {
    if (event.job !== this.jobId || !this.picture || FINISHED.includes(this.job?.state)) return;
    this.events += 1;
    this.progress = event;
    const { paths } = this.picture;
    if (event.measured_position_um) {
      if (!paths.measured) { // nothing was measured when the page came: what it loaded was the estimate
        paths.measured = new BoundedPath();
        paths.estimated = null; // a tracker measures this robot: its measurements are the path drawn
        this.plot.setPaths(paths);
      }
      const [x, y] = event.measured_position_um;
      paths.measured.push(x, y);
      this.plot.setRobot([x, y], "measured");
      if (event.deviation_um !== undefined) {
        this.deviation = { value: event.deviation_um, how: "measured, to the curve (the closed loop's foot point)" };
        this.worst = Math.max(this.worst ?? 0, event.worst_deviation_um);
      } else if (this.picture.geometry) {
        const d = distanceToPolylines(this.picture.geometry.curve.map((r) => r.centre_um), x, y);
        this.deviation = { value: d, how: "measured, to the curve as drawn (≈)" };
        this.worst = Math.max(this.worst ?? 0, d);
      }
    } else if (event.estimated_position_um) {
      if (!paths.estimated) {
        paths.estimated = new BoundedPath();
        this.plot.setPaths(paths);
      }
      const [x, y] = event.estimated_position_um;
      paths.estimated.push(x, y);
      this.plot.setRobot([x, y], "estimated");
    }
    this.plot.requestDraw();
    if (this.visible) this.render();
  }

  onReplan(event) {
    if (event.job !== this.jobId || !this.picture) return;
    this.plot.replans.push(event.from_um);
    this.plot.setReplans(this.plot.replans);
    if (this.visible) this.render();
  }

  render() {
    const job = this.job;
    if (!job) return;
    const p = this.progress;
    const done = p ? p.segments_done : job.progress.segments_done;
    const total = p ? p.segments_total : job.progress.segments_total;
    const running = ["running", "paused"].includes(job.state);
    // a closed loop makes its segments as it goes: how far along the curve it is measured to be says more
    const alongCurve = running && p?.curve_fraction !== undefined && p.curve_fraction !== null ? p.curve_fraction : null;
    const fraction = job.state === "completed" ? 1 : alongCurve ?? (total ? Math.min(done / total, 1) : null);
    const startedAt = job.timings.started_at;
    const runningS = startedAt ? (job.timings.finished_at ?? Date.now() / 1000) - startedAt : null;
    let eta = null;
    if (job.state === "running" && alongCurve !== null) {
      eta = alongCurve > 0.02 ? runningS * (1 - alongCurve) / alongCurve : null; // by the pace so far (pauses included)
    } else if (job.state === "running" && total) {
      const estimated = job.timings.estimated_duration_s;
      eta = done >= total ? 0 : estimated ? estimated * (total - done) / total : done > 0 ? runningS * (total - done) / done : null;
    }
    document.getElementById("live-title").textContent = `Job #${job.id}${job.name ? ` "${job.name}"` : ""} on ${job.robot}`;
    this.bar.style.width = `${100 * (fraction ?? 0)}%`;
    const tracking = job.tracking;
    const measuredAt = p?.measured_at;
    const quality = job.quality;
    facts(this.facts, [
      ["state", el("span", { class: `state ${stateClass(job.state)}` }, job.state)],
      ["why", job.reason || "–"],
      ["curve", job.curve.description],
      ["ε", um(job.epsilon_um)],
      ["progress", alongCurve !== null ? `${percent(alongCurve)} of the curve (measured), ${done} segments executed`
        : total ? `${done} of ${total} segments (${percent(fraction)})` : "–"],
      ["leg", p ? String(p.leg) : String(job.progress.leg)],
      ["running for", seconds(runningS)],
      ["ETA", eta === null ? "–" : seconds(eta)],
      [running ? "robot at" : "last seen at", p?.measured_position_um ? `${point(p.measured_position_um)} measured${measuredAt ? `, ${Math.max(0, Math.round(Date.now() - measuredAt * 1000))} ms ago` : ""}`
        : p ? `${point(p.estimated_position_um)} estimated (no tracker)`
          : this.picture?.path.last ? `${point(this.picture.path.last)} ${this.picture.trace.source === "estimate" ? "estimated" : "measured"}` : "–"],
      ["deviation now", this.deviation && running ? el("span", { title: this.deviation.how }, `${um(this.deviation.value, 3)} (${number(this.deviation.value / job.epsilon_um, 3)} ε)`) : "–"],
      ["worst so far", this.worst === null ? "–" : `${um(this.worst, 3)} (${number(this.worst / job.epsilon_um, 3)} ε)${quality ? ", by the verdict" : ""}`],
      ["tracking", tracking ? `${tracking.mode} loop${tracking.why ? `: ${tracking.why}` : ""}` : job.request.tracking || "the robot's default"],
      ["drives", job.plan?.drives && job.plan.drives !== "single"
        ? `${job.plan.drives}: ${job.plan.pair_legs} of ${job.plan.switching_points} legs on two sectors` : job.request.drives || "single"],
      tracking?.mode === "closed" ? ["re-plans", String(this.plot.replans.length)] : null,
      quality ? ["verdict", el("span", { class: `state ${quality.in_tube ? "good" : "bad"}` },
        quality.in_tube ? "in the tube" : "LEFT THE TUBE")] : null,
      ["created", clock(job.timings.created_at)],
    ]);
    const id = job.id;
    available(document.getElementById("live-pause"), job.state === "running", `job #${id} is ${job.state}`);
    available(document.getElementById("live-resume"), job.state === "paused", `job #${id} is ${job.state}`);
    available(document.getElementById("live-cancel"), !FINISHED.includes(job.state), `job #${id} is ${job.state}`);
  }
}
