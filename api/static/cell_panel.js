// The cell panel: which adapters serve the cell, each device and whether it is alive, and
// the software e-stop (with a confirmation) and its release. Re-read on every cell event.

import { api, ApiError } from "./api.js";
import { h, announce } from "./dom.js";

export class CellPanel {
  constructor(root, { role }) {
    this.root = root;
    this.role = role;
    this.dialog = document.getElementById("confirm-stop");
    this.error = h("p", { class: "error", role: "alert" });
    this.refresh();
  }

  async refresh() {
    try {
      this.render(await api("/cell"));
    } catch (e) {
      this.root.replaceChildren(h("p", { class: "error" }, e.message));
    }
  }

  render(cell) {
    const controls = [];
    if (this.role === "operator") {
      controls.push(cell.stopped
        ? h("button", { type: "button", onclick: () => this.resume() }, "Resume the cell")
        : h("button", { type: "button", class: "danger", onclick: () => this.askStop() },
            "Stop the cell"));
    }
    this.root.replaceChildren(...[
      cell.stopped ? h("p", { class: "stopped-banner", id: "cell-stopped", role: "status" },
        "Cell stopped: all motion halted") : null,
      h("dl", {},
        h("dt", {}, "Name"), h("dd", {}, cell.name),
        h("dt", {}, "Adapters"), h("dd", { id: "cell-adapters" }, cell.adapters),
        h("dt", {}, "Worker"), h("dd", { class: "alive", dataset: { alive: cell.worker_alive } },
          cell.worker_alive ? "alive" : "not running"),
        h("dt", {}, "State"), h("dd", { id: "cell-state" }, cell.stopped ? "stopped" : "running")),
      h("h3", {}, "Devices"),
      h("ul", { class: "devices", "aria-label": "Devices" }, cell.devices.map((d) =>
        h("li", { dataset: { device: d.name } }, h("span", {}, `${d.role} ${d.name}`),
          h("span", { class: "alive", dataset: { alive: d.alive } },
            d.alive ? "alive" : "not answering")))),
      cell.devices.length ? null : h("p", { class: "muted" }, "No devices reported."),
      h("div", { class: "buttons" }, controls), this.error].filter(Boolean));
  }

  askStop() {
    this.dialog.returnValue = "";
    this.dialog.addEventListener("close", () => {
      if (this.dialog.returnValue === "stop") this.stop();
    }, { once: true });
    this.dialog.showModal();
  }

  async stop() {
    this.error.textContent = "";
    try {
      const out = await api("/cell/stop", { method: "POST" });
      announce(`Cell stopped; paused ${out.paused_jobs.length} job(s)`);
    } catch (e) {
      this.error.textContent = e instanceof ApiError ? e.message : String(e);
    }
    this.refresh();
  }

  async resume() {
    this.error.textContent = "";
    try {
      await api("/cell/resume", { method: "POST" });
      announce("Cell resumed; paused jobs stay paused until resumed");
    } catch (e) {
      this.error.textContent = e.message;
    }
    this.refresh();
  }

  onEvent(event) {
    if (event.type === "cell" || event.type === "devices") this.refresh();
  }
}
