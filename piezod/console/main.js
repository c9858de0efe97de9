// The console: one page, four views (#/robots, #/live, #/jobs and #/jobs/ID, #/submit), the ESTOP always there.

import { api, watchEvents } from "./api.js";
import { askForKey, updateAccess } from "./dialogs.js";
import { JobsView, JobView } from "./jobs.js";
import { LiveView } from "./live.js";
import { RobotsView } from "./robots.js";
import { SubmitView } from "./submit.js";

const state = {
  robots: [], // RobotOut, as GET /v1/robots answered last
  listeners: new Set(),
  setRobots(robots) {
    this.robots = robots;
    this.listeners.forEach((f) => f(robots));
  },
};

const views = {
  robots: new RobotsView(state),
  live: new LiveView(state),
  jobs: new JobsView(state),
  job: new JobView(state),
  submit: new SubmitView(state),
};
let current = null;

function route() {
  const [, name = "robots", id = null] = (location.hash || "#/robots").split("/");
  const key = name === "jobs" && id ? "job" : name in views ? name : "robots";
  for (const [k, view] of Object.entries(views)) {
    document.getElementById(`view-${k}`).hidden = k !== key;
    if (k !== key && view === current) view.hide?.();
  }
  for (const a of document.querySelectorAll("nav#tabs a")) {
    a.classList.toggle("active", a.dataset.tab === (key === "job" ? "jobs" : key));
  }
  current = views[key];
  current.show(id === null ? null : /^[1-9][0-9]{0,18}$/.test(id) ? Number(id) : NaN); // NaN: not a job number
}

async function estop() {
  const result = document.getElementById("estop-result");
  if (!api.canEstop() && !(await askForKey("ESTOP, like every change, needs this daemon's API key."))) {
    result.hidden = false;
    result.textContent = "ESTOP not sent: it needs the API key.";
    return;
  }
  const clicked = performance.now();
  try {
    const answer = await api.post("/v1/estop", undefined, { keepalive: true });
    const ms = Math.round(performance.now() - clicked);
    const offline = answer.not_connected.length ? `; not answering now: ${answer.not_connected.join(", ")}` : "";
    result.textContent = `ESTOP sent to ${answer.estopped.join(", ") || "no robot"} (answered in ${ms} ms)${offline}. `
      + "Each robot stays stopped until its fault is cleared and its queue resumed (Robots).";
  } catch (err) {
    result.textContent = `ESTOP FAILED: ${err.detail || err}. Cut the robot's power.`;
  }
  result.hidden = false;
  refreshRobots();
}

async function refreshRobots() {
  try {
    const answer = await api.get("/v1/robots");
    state.setRobots(answer.robots);
  } catch {
    // shown by the stream's state; the next poll tries again
  }
}

async function start() {
  document.getElementById("estop").addEventListener("click", estop);
  document.getElementById("access").addEventListener("click", () => {
    if (api.key) api.setKey(null);
    else if (api.keyRequired) askForKey();
  });
  document.getElementById("read-only-key").addEventListener("click", () => askForKey());
  api.onAccessChange(() => {
    updateAccess();
    current?.accessChanged?.();
  });
  try {
    const health = await api.get("/healthz");
    api.keyRequired = health.api_key_required;
    api.estopNeedsKey = health.estop_needs_key;
    api.version = health.version;
    document.getElementById("version").textContent = health.version;
  } catch {
    // the daemon answers later: the stream's state says so meanwhile
  }
  updateAccess();
  window.addEventListener("hashchange", route);
  route();
  await refreshRobots();
  setInterval(refreshRobots, 1000); // positions and the tracker's age; robot events bring changes at once
  const pill = document.getElementById("stream-state");
  watchEvents({
    state(text, ok) {
      pill.textContent = ok ? "live" : text;
      pill.className = `pill ${ok ? "live" : "down"}`;
    },
    resync() {
      refreshRobots();
      Object.values(views).forEach((v) => v.resync?.());
    },
    job(event) {
      Object.values(views).forEach((v) => v.onJob?.(event));
      refreshRobots();
    },
    progress(event) {
      views.live.onProgress(event);
      views.job.onProgress?.(event);
    },
    robot() {
      refreshRobots();
    },
    replan(event) {
      views.live.onReplan(event);
    },
  });
}

window.piezod = { api, views, state }; // for a person at the browser's console, and for the tests
start();
