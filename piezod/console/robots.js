// Robots: each one's link, board, queue, position (measured, with its age; estimated), calibration, faults;
// clear a fault, resume or hold its queue, stop it alone.

import { api } from "./api.js";
import { available, change, confirmAction } from "./dialogs.js";
import { el, facts, number, point, stateClass } from "./format.js";

export class RobotsView {
  constructor(state) {
    this.state = state;
    this.cards = document.getElementById("robot-cards");
    this.built = new Map(); // robot name → its card's parts
    state.listeners.add((robots) => this.render(robots));
  }

  show() {
    this.render(this.state.robots);
  }

  accessChanged() {
    this.render(this.state.robots);
  }

  render(robots) {
    if (document.getElementById("view-robots").hidden) return;
    if (!robots.length) {
      this.cards.replaceChildren(el("p", { class: "muted" }, "No robots answer yet (GET /v1/robots)."));
      this.built.clear();
      return;
    }
    for (const robot of robots) {
      let card = this.built.get(robot.name);
      if (!card) {
        card = this.build(robot.name);
        this.built.set(robot.name, card);
      }
      this.fill(card, robot);
    }
    const wanted = robots.map((r) => this.built.get(r.name).root);
    const shown = [...this.cards.children];
    if (wanted.length !== shown.length || wanted.some((card, i) => card !== shown[i])) {
      this.cards.replaceChildren(...wanted); // only when robots come or go: a focused button stays focused
    }
  }

  build(name) {
    const error = el("p", { class: "error", role: "alert" });
    const say = (text) => { error.textContent = text; };
    const card = {
      root: null, title: el("span", {}, name), badges: el("span"), facts: el("dl", { class: "facts" }), error,
      clear: el("button", { type: "button", class: "change" }, "Clear fault"),
      resume: el("button", { type: "button", class: "change primary" }, "Resume queue"),
      hold: el("button", { type: "button", class: "change" }, "Hold queue"),
      stop: el("button", { type: "button", class: "change stop danger" }, `ESTOP ${name} only`),
    };
    card.root = el("article", { class: "card", "data-robot": name },
      el("h2", {}, card.title, card.badges), card.facts,
      el("div", { class: "actions" }, card.clear, card.resume, card.hold, card.stop), error);
    card.clear.addEventListener("click", () => change(async () => {
      const robot = await api.post(`/v1/robots/${encodeURIComponent(name)}/clear-fault`);
      say(robot.estopped ? "" : "Fault cleared; the queue stays held until you resume it.");
    }, say));
    card.resume.addEventListener("click", () => this.resume(name, say));
    card.hold.addEventListener("click", () => change(async () => {
      await api.post(`/v1/robots/${encodeURIComponent(name)}/queue/hold`);
      say("Held: the job running now goes on, nothing more starts.");
    }, say));
    card.stop.addEventListener("click", () => change(
      () => api.post(`/v1/estop?robot=${encodeURIComponent(name)}`), say, { estop: true }));
    return card;
  }

  async resume(name, say) {
    const robot = this.state.robots.find((r) => r.name === name);
    let what = "Nothing is queued: the next job submitted will start.";
    if (robot?.next_job) {
      try {
        const job = await api.get(`/v1/jobs/${robot.next_job}`);
        what = `Job #${job.id}${job.name ? ` "${job.name}"` : ""} (${job.curve.description}, ε ${number(job.epsilon_um)} µm) `
          + "will start, from where the robot stands now.";
      } catch {
        what = `Job #${robot.next_job} will start, from where the robot stands now.`;
      }
    }
    if (!(await confirmAction(`Resume robot ${name}'s queue? ${what}`, "Resume the queue"))) return;
    await change(() => api.post(`/v1/robots/${encodeURIComponent(name)}/queue/resume`), say);
  }

  fill(card, r) {
    const link = r.connected ? "connected" : "disconnected";
    const board = r.estopped ? "estopped" : r.board_state || "unknown";
    card.badges.replaceChildren(
      el("span", { class: `state ${stateClass(link)}` }, link),
      el("span", { class: `state ${r.estopped ? "bad" : stateClass(board)}` }, `board ${board}`),
      el("span", { class: `state ${stateClass(r.queue)}` }, `queue ${r.queue}`),
    );
    const m = r.position.measured;
    const measured = m
      ? `${point([m.x_um, m.y_um])}, ${Math.round(m.age_ms)} ms old${m.stale ? " (STALE)" : ""}, from ${m.source}`
      : r.tracker ? "nothing from the tracker yet" : "no tracker";
    const c = r.calibration;
    const t = r.tracker;
    const s = r.link_stats;
    facts(card.facts, [
      ["link", `${r.link}${r.problem ? ` — ${r.problem}` : ""}`],
      ["board", `${board}${r.protocol ? `, protocol ${r.protocol}, firmware ${r.firmware}` : ""}${r.emulated ? " (emulated)" : ""}`],
      ["faults", r.fault_names.length ? r.fault_names.join(", ") : r.faults === null ? "–" : "none"],
      ["queue", `${r.queue}${r.queue_reason ? `: ${r.queue_reason}` : ""}`],
      ["running", r.current_job ? el("a", { href: `#/live/${r.current_job}` }, `job #${r.current_job}`) : "–"],
      ["next", r.next_job ? el("a", { href: `#/jobs/${r.next_job}` }, `job #${r.next_job}`) : "–"],
      ["measured", measured],
      ["estimated", `${point([r.position.estimated.x_um, r.position.estimated.y_um])} (dead reckoning)`],
      ["tracker", t ? `${t.source}: ${t.connected ? "connected" : "DOWN"}${t.problem ? ` — ${t.problem}` : ""}, σ ${number(t.noise_um)} µm, `
        + `latency ${number(t.latency_ms)} ms, ${t.samples_received} samples` : "none"],
      ["calibration", `${c.source}${c.measured_at ? ` (job #${c.measured_by_job})` : ""}: `
        + c.sector_angles_deg.map((a, i) => `${i + 1}: ${number(a, 4)}° at ${number(c.speed_now_um_s[i], 3)} µm/s`).join(", ")],
      ["pairs", c.pair_gain ? c.pair_gain.map((k, i) => `${i + 1}+${(i + 1) % c.sectors + 1}: κ ${number(k, 3)}, β ${number(c.pair_bias_deg[i], 2)}°`).join(", ")
        + `; steered ${number(c.pair_ratio_range[0])}–${number(c.pair_ratio_range[1])}` : "not calibrated (superposition)"],
      ["excitation", `${number(c.amplitude_v)} V, ${c.frequency_hz} Hz`],
      ["board queue", r.queue_depth === null ? "–" : `${r.queue_depth} segments`],
      ["link stats", `${s.frames_sent} frames out, ${s.frames_received} in, ${s.retransmissions} retransmitted, `
        + `${s.crc_errors + s.decode_errors + s.garbled} bad${s.rtt_ms === null ? "" : `, RTT ${number(s.rtt_ms, 3)} ms`}`],
    ]);
    const faulted = r.estopped || r.fault_names.length > 0 || ["fault", "estop"].includes(r.board_state);
    available(card.clear, r.connected && faulted, "no fault to clear");
    available(card.resume, r.queue === "held", "the queue is not held");
    available(card.hold, r.queue !== "held", "the queue is held already");
    available(card.stop, true);
  }
}
