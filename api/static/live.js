// Server-sent events with resumption. The browser's EventSource reconnects by itself after
// a dropped connection and sends Last-Event-ID; when the server refuses it (a restart in
// progress, a proxy error) it gives up, so this reopens it after a pause, from the last id
// seen. EventSource cannot send headers: the token goes as ?access_token= (GET only).

import { token } from "./api.js";

const REOPEN_MS = 2000;

export class Live {
  constructor(path, handlers, { types = ["job", "stage", "progress", "artifact", "cell", "devices"] } = {}) {
    this.path = path;
    this.handlers = handlers;
    this.types = types;
    this.lastId = null;
    this.closed = false;
    this.timer = null;
    this.open();
  }

  open() {
    const params = new URLSearchParams({ access_token: token() ?? "" });
    if (this.lastId !== null) params.set("after", this.lastId);
    const source = new EventSource(`${this.path}?${params}`);
    this.source = source;
    for (const type of this.types) {
      source.addEventListener(type, (msg) => {
        if (msg.lastEventId) this.lastId = msg.lastEventId;
        this.handlers.event?.(JSON.parse(msg.data));
      });
    }
    source.addEventListener("end", (msg) => {
      this.handlers.end?.(JSON.parse(msg.data));
      this.close();
    });
    source.onopen = () => this.handlers.state?.("live");
    source.onerror = () => {
      if (this.closed) return;
      if (source.readyState === EventSource.CLOSED) {
        this.handlers.state?.("reconnecting");
        this.timer = setTimeout(() => { if (!this.closed) this.open(); }, REOPEN_MS);
      } else {
        this.handlers.state?.("reconnecting");  // the browser retries by itself
      }
    };
  }

  close() {
    this.closed = true;
    clearTimeout(this.timer);
    this.source?.close();
  }
}
