// The jobs view: the queue and recent jobs, a status filter, and the form that starts a job.

import { api } from "./api.js";
import { h, label, seconds, since, time, announce } from "./dom.js";

const STATUSES = ["queued", "isolate", "grasp", "classify", "unfold", "spread", "fold",
                  "paused", "done", "failed", "cancelled"];
const SCENARIOS = ["spread", "folded", "hanging", "pile"];
const CATEGORIES = ["towel", "shorts", "pants", "tshirt", "shirt"];
const PAGE = 50;

export class JobsView {
  constructor(root, { role, status }) {
    this.root = root;
    this.role = role;
    this.status = STATUSES.includes(status) ? status : "";
    this.render();
    this.refresh();
  }

  render() {
    const filter = h("select", { id: "status-filter", onchange: (e) => {
      this.status = e.target.value;
      location.hash = this.status ? `#/jobs?status=${this.status}` : "#/jobs";
    } }, h("option", { value: "" }, "all"),
    STATUSES.map((s) => h("option", { value: s, selected: s === this.status }, label(s))));
    this.body = h("tbody");
    this.summary = h("p", { class: "muted", "aria-live": "polite" });
    this.root.replaceChildren(
      h("h2", {}, "Jobs"),
      ...(this.role === "operator" ? [this.form()] : []),
      h("div", { class: "toolbar" },
        h("div", { class: "field" }, h("label", { for: "status-filter" }, "Status"), filter)),
      this.summary,
      h("table", { "aria-label": "Jobs" },
        h("thead", {}, h("tr", {}, ["Job", "Status", "Scenario", "Garments", "Created",
                                    "Duration", "Failure"].map((c) => h("th", { scope: "col" }, c)))),
        this.body),
    );
  }

  form() {
    const error = h("p", { class: "error", role: "alert" });
    const form = h("form", { class: "new-job card", "aria-labelledby": "new-job-title",
                             onsubmit: (e) => this.submit(e, form, error) },
      h("h3", { id: "new-job-title" }, "Start a job"),
      h("div", { class: "field" }, h("label", { for: "scenario" }, "Scenario"),
        h("select", { id: "scenario", name: "scenario" },
          SCENARIOS.map((s) => h("option", { value: s }, s)))),
      h("fieldset", {}, h("legend", {}, "Garments"),
        CATEGORIES.map((c) => h("label", {},
          h("input", { type: "checkbox", name: "garments", value: c }), ` ${c}`))),
      h("div", { class: "field" }, h("label", { for: "seed" }, "Seed (simulated cell)"),
        h("input", { id: "seed", name: "seed", type: "number", min: 0, max: 2147483647,
                     step: 1, inputmode: "numeric" })),
      h("button", { type: "submit" }, "Start job"),
      error);
    return form;
  }

  async submit(event, form, error) {
    event.preventDefault();
    const data = new FormData(form);
    const body = { scenario: data.get("scenario"), garments: data.getAll("garments") };
    const seed = data.get("seed");
    if (seed !== "") body.seed = Number(seed);
    error.textContent = "";
    try {
      const job = await api("/jobs", { method: "POST", body });
      announce(`Job ${job.id} started`);
      location.hash = `#/jobs/${job.id}`;
    } catch (e) {
      error.textContent = e.message;
    }
  }

  async refresh() {
    const query = new URLSearchParams({ limit: PAGE });
    if (this.status) query.set("status", this.status);
    try {
      const page = await api(`/jobs?${query}`);
      this.summary.textContent = `${page.total} job${page.total === 1 ? "" : "s"}` +
        (page.total > page.items.length ? `, the newest ${page.items.length} shown` : "");
      this.body.replaceChildren(...page.items.map((job) => this.row(job)));
    } catch (e) {
      this.summary.textContent = e.message;
    }
  }

  row(job) {
    return h("tr", { dataset: { job: job.id } },
      h("td", {}, h("a", { href: `#/jobs/${job.id}` }, job.id)),
      h("td", {}, h("span", { class: "status", dataset: { status: job.status } },
        label(job.status))),
      h("td", {}, job.scenario),
      h("td", {}, job.garments.join(", ") || "–"),
      h("td", {}, time(job.created_at)),
      h("td", {}, seconds(since(job.started_at, job.finished_at))),
      h("td", {}, job.failure ? job.failure.code : ""));
  }

  // Any event of the cell may change the list: re-read it, at most a few times a second.
  onEvent(event) {
    if (event.type !== "job" && event.type !== "stage") return;
    if (this.pending) return;
    this.pending = setTimeout(() => { this.pending = null; this.refresh(); }, 250);
  }

  close() { clearTimeout(this.pending); }
}
