// The job view: the six stages in a row, the state machine with the job's state marked, the
// latest camera frame of each stage with its overlay (older ones can be browsed), the event
// log, the failure, and the operator's controls. Live from GET /jobs/{id}/events.

import { api, artifactUrl } from "./api.js";
import { h, label, seconds, since, time, announce } from "./dom.js";
import { drawFsm } from "./fsm_view.js";
import { Live } from "./live.js";

const STAGE_STATES = ["isolate", "grasp", "classify", "unfold", "spread", "fold"];
const CONTROLS = [
  { action: "pause", text: "Pause", when: (s) => s === "queued" || STAGE_STATES.includes(s) },
  { action: "resume", text: "Resume", when: (s) => s === "paused" },
  { action: "cancel", text: "Cancel", when: (s) => !["done", "cancelled"].includes(s) },
  { action: "retry", text: "Retry", when: (s) => s === "failed" },
];
const LOG_MAX = 500;

export class JobView {
  constructor(root, { role, jobId }) {
    this.root = root;
    this.role = role;
    this.jobId = jobId;
    this.job = null;
    this.frameIndex = {};  // stage -> index of the frame shown (absent: the latest)
    this.progress = {};    // stage -> latest progress message
    this.fsmState = null;
    this.render();
    this.load().then(() => {
      this.live = new Live(`/jobs/${encodeURIComponent(jobId)}/events`, {
        event: (e) => this.onEvent(e),
        end: (e) => this.setLink(`finished (${e.status})`),
        state: (s) => this.setLink(s),
      });
    });
    this.ticker = setInterval(() => this.tick(), 1000);  // running stages' clocks, no I/O
  }

  render() {
    this.heading = h("h2", {}, `Job ${this.jobId}`);
    this.summary = h("dl", { class: "summary" });
    this.link = h("p", { class: "muted", "aria-live": "polite" }, "connecting…");
    this.controls = h("div", { class: "buttons", role: "group", "aria-label": "Job controls" });
    this.controlError = h("p", { class: "error", role: "alert" });
    this.failure = h("div", { "aria-live": "polite" });
    this.pipeline = h("ol", { class: "pipeline", "aria-label": "Pipeline stages" });
    this.fsm = h("div", { class: "fsm" });
    this.frames = h("div", { class: "frames" });
    this.log = h("ol", {});
    this.root.replaceChildren(
      h("p", {}, h("a", { href: "#/jobs" }, "← All jobs")),
      this.heading, this.link, this.summary,
      ...(this.role === "operator" ? [this.controls, this.controlError] : []),
      this.failure,
      h("h3", {}, "Pipeline"), this.pipeline,
      h("h3", {}, "Camera views"), this.frames,
      h("h3", {}, "State machine"), this.fsm,
      h("h3", {}, "Events"), h("div", { class: "log", tabindex: 0, role: "log",
                                        "aria-label": "Event log" }, this.log),
    );
  }

  async load() {
    try {
      this.job = await api(`/jobs/${encodeURIComponent(this.jobId)}`);
    } catch (e) {
      this.link.textContent = e.message;
      return;
    }
    this.update();
  }

  setLink(state) { this.link.textContent = `Live updates: ${state}`; }

  update() {
    const job = this.job;
    this.heading.replaceChildren(`Job ${job.id} `, h("span", {
      class: "status", id: "job-status", dataset: { status: job.status } }, label(job.status)));
    const rows = [
      ["Scenario", job.scenario], ["Garments", job.garments.join(", ") || "–"],
      ["Seed", job.seed ?? "–"], ["Created", time(job.created_at)],
      ["Started", time(job.started_at)], ["Finished", time(job.finished_at)],
      ["Duration", seconds(since(job.started_at, job.finished_at))],
    ];
    if (job.pause_reason) rows.push(["Paused by", job.pause_reason]);
    this.summary.replaceChildren(...rows.flatMap(([k, v]) => [h("dt", {}, k), h("dd", {}, v)]));
    this.controls.replaceChildren(...CONTROLS.filter((c) => c.when(job.status)).map((c) =>
      h("button", { type: "button", class: c.action === "cancel" ? "danger" : "",
                    onclick: (e) => this.control(c.action, e.target) }, c.text)));
    this.failure.replaceChildren(...this.failures());
    this.pipeline.replaceChildren(...job.stages.map((s) => this.stageBox(s)));
    this.updateFrames();
    if (this.fsmState !== job.status) this.updateFsm(job.status);
  }

  failures() {
    const out = [];
    const failed = this.job.stages.filter((s) => s.outcome_code && s.status !== "done");
    if (this.job.failure) {
      out.push(h("div", { class: "failure", role: "status" },
        h("strong", {}, `Failed: ${this.job.failure.code}`), " ", this.job.failure.message ?? ""));
    }
    for (const s of failed) {
      if (this.job.failure && s.status === "failed") continue;
      const what = s.status === "running" ? `${s.stage} retried after ${s.outcome_code}`
        : `${s.stage}: ${s.outcome_code}`;
      out.push(h("div", { class: "failure" }, h("strong", {}, what), " ", s.message ?? ""));
    }
    return out;
  }

  stageBox(s) {
    const measures = Object.entries(s.measurements ?? {});
    const running = s.status === "running";
    return h("li", { dataset: { stage: s.stage, status: s.status }, "aria-label":
                     `${s.stage}: ${label(s.status)}` },
      h("div", { class: "name" }, s.stage),
      h("div", { class: "status", dataset: { status: s.status } }, label(s.status)),
      h("div", { class: "duration", dataset: { started: running ? s.started_at : "" } },
        seconds(s.duration_s ?? (running ? since(s.started_at) : null))),
      h("div", { class: "muted" }, `attempts ${s.attempts}` +
        (s.interruptions ? `, interrupted ${s.interruptions}` : "")),
      running && this.progress[s.stage] ? h("div", { class: "muted" }, this.progress[s.stage])
        : null,
      measures.length ? h("details", {}, h("summary", {}, "Measurements"),
        h("dl", {}, measures.flatMap(([k, v]) => [h("dt", {}, k),
          h("dd", {}, typeof v === "number" ? +v.toFixed(4) : String(v))]))) : null);
  }

  tick() {
    for (const el of this.pipeline.querySelectorAll(".duration[data-started]")) {
      if (el.dataset.started) el.textContent = seconds(since(el.dataset.started));
    }
  }

  updateFrames() {
    const withFrames = this.job.stages.filter((s) =>
      s.artifacts.some((a) => a.media_type.startsWith("image/")));
    if (!withFrames.length) {
      this.frames.replaceChildren(h("p", { class: "muted" }, "No camera frames yet."));
      return;
    }
    this.frames.replaceChildren(...withFrames.map((s) => this.frame(s)));
  }

  frame(s) {
    const images = s.artifacts.filter((a) => a.media_type.startsWith("image/"));
    const n = images.length;
    const i = Math.min(this.frameIndex[s.stage] ?? n - 1, n - 1);
    const art = images[i];
    const img = h("img", { alt: `${s.stage}: ${art.name} (frame ${i + 1} of ${n})`,
                           dataset: { artifact: art.name } });
    artifactUrl(art.url).then((u) => { img.src = u; }, () => { img.alt += " (not loaded)"; });
    const go = (k) => { this.frameIndex[s.stage] = k; this.updateFrames(); };
    return h("div", { class: "frame", dataset: { stage: s.stage } }, h("figure", {}, img,
      h("figcaption", {},
        h("strong", {}, s.stage), ` ${art.name} · ${time(art.created_at)} · `,
        h("span", { "aria-live": "polite" }, `frame ${i + 1} of ${n}`),
        h("button", { type: "button", class: "secondary", disabled: i === 0,
                      "aria-label": `Older ${s.stage} frame`, onclick: () => go(i - 1) }, "◀"),
        h("button", { type: "button", class: "secondary", disabled: i === n - 1,
                      "aria-label": `Newer ${s.stage} frame`, onclick: () => go(i + 1) }, "▶"),
        i !== n - 1 ? h("button", { type: "button", class: "secondary",
                                    onclick: () => { delete this.frameIndex[s.stage];
                                                     this.updateFrames(); } }, "Latest")
          : null)));
  }

  async updateFsm(state) {
    this.fsmState = state;
    try {
      const fsm = await api(`/fsm?state=${encodeURIComponent(state)}`);
      if (this.fsmState !== state) return;  // a newer state arrived meanwhile
      this.fsm.replaceChildren(drawFsm(fsm.mermaid),
        h("details", {}, h("summary", {}, "Mermaid source"), h("pre", {}, fsm.mermaid)));
    } catch (e) {
      this.fsm.replaceChildren(h("p", { class: "error" }, e.message));
    }
  }

  async control(action, button) {
    button.disabled = true;
    this.controlError.textContent = "";
    try {
      this.job = await api(`/jobs/${encodeURIComponent(this.jobId)}/${action}`,
                           { method: "POST" });
      announce(`Job ${this.jobId}: ${label(this.job.status)}`);
      this.update();
    } catch (e) {
      this.controlError.textContent = e.message;
      button.disabled = false;
    }
  }

  onEvent(e) {
    // The job's stream and, once it has ended, the cell's stream both carry this job's
    // events; a stream that reconnects replays from its own last id. Show each event once.
    if (typeof e.id === "number") {
      if (e.id <= (this.lastEventId ?? -1)) return;
      this.lastEventId = e.id;
    }
    this.appendLog(e);
    if (e.type === "progress") {
      this.progress[e.data.stage] = e.data.message
        ? `${e.data.message} (${Math.round(100 * e.data.fraction)} %)`
        : `${Math.round(100 * e.data.fraction)} %`;
    }
    if (e.type === "job" && e.data.status) announce(`Job ${this.jobId}: ${label(e.data.status)}`);
    // The event says what changed; the job itself is re-read so the view shows one state.
    if (this.pending) return;
    this.pending = setTimeout(() => { this.pending = null; this.load(); }, 100);
  }

  appendLog(e) {
    const d = e.data ?? {};
    let text = "";
    if (e.type === "job") text = `${d.from ?? "–"} → ${d.status}` + (d.trigger ? ` (${d.trigger})` : "")
      + (d.failure_code ? ` · ${d.failure_code}` : "");
    else if (e.type === "stage") text = `${d.stage} ${label(d.status)}` +
      (d.outcome_code ? ` · ${d.outcome_code}${d.message ? `: ${d.message}` : ""}` : "");
    else if (e.type === "progress") text = `${d.stage} ${Math.round(100 * d.fraction)} %` +
      (d.message ? ` ${d.message}` : "");
    else if (e.type === "artifact") text = `${d.stage} saved ${d.name}`;
    else text = JSON.stringify(d);
    this.log.append(h("li", { dataset: { type: e.type } },
      `#${e.id} ${time(e.at)} ${e.type}: ${text}`));
    while (this.log.children.length > LOG_MAX) this.log.firstChild.remove();
    const box = this.log.parentElement;
    if (box.scrollHeight - box.scrollTop - box.clientHeight < 60) box.scrollTop = box.scrollHeight;
  }

  close() {
    this.live?.close();
    clearInterval(this.ticker);
    clearTimeout(this.pending);
  }
}
