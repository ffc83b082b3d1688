// The dashboard's entry point: sign-in, the hash router (#/jobs, #/jobs/<id>), and the one
// cell-wide event stream (GET /events) that keeps the jobs view and the cell panel live.

import { api, forgetArtifacts, setToken, token } from "./api.js";
import { CellPanel } from "./cell_panel.js";
import { JobView } from "./job_view.js";
import { JobsView } from "./jobs_view.js";
import { Live } from "./live.js";

const loginSection = document.getElementById("login");
const appSection = document.getElementById("app");
const main = document.getElementById("main");
let session = null;  // { role, view, panel, live }

async function signIn(value) {
  setToken(value);
  try {
    return (await api("/auth/whoami")).role;
  } catch (e) {
    setToken(null);
    throw e;
  }
}

function showLogin(message = "") {
  session?.live.close();
  session?.view?.close?.();
  session = null;
  forgetArtifacts();
  appSection.hidden = true;
  document.getElementById("who").hidden = true;
  document.getElementById("logout").hidden = true;
  loginSection.hidden = false;
  document.getElementById("login-error").textContent = message;
  document.getElementById("token").focus();
}

function start(role) {
  loginSection.hidden = true;
  appSection.hidden = false;
  const who = document.getElementById("who");
  who.textContent = `Signed in as ${role}`;
  who.hidden = false;
  document.getElementById("logout").hidden = false;
  const panel = new CellPanel(document.getElementById("cell-body"), { role });
  session = { role, panel, view: null, live: null };
  session.live = new Live("/events", {
    event: (e) => {
      panel.onEvent(e);
      session?.view?.onCellEvent?.(e);
    },
  });
  route();
}

function route() {
  if (!session) return;
  session.view?.close?.();
  const hash = location.hash.replace(/^#/, "") || "/jobs";
  const [path, query] = hash.split("?");
  const job = path.match(/^\/jobs\/([A-Za-z0-9_-]+)$/);
  if (job) {
    session.view = new JobView(main, { role: session.role, jobId: job[1] });
    session.view.onCellEvent = (e) => {
      // After the job's own stream has ended (done, cancelled), a retry or a late event
      // still reaches the view through the cell's stream.
      if (e.job_id === job[1] && session.view.live?.closed) session.view.onEvent(e);
    };
  } else {
    const status = new URLSearchParams(query ?? "").get("status") ?? "";
    const view = new JobsView(main, { role: session.role, status });
    view.onCellEvent = (e) => view.onEvent(e);
    session.view = view;
  }
  main.focus({ preventScroll: true });
}

document.getElementById("login-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const input = document.getElementById("token");
  try {
    start(await signIn(input.value.trim()));
    input.value = "";
  } catch (e) {
    showLogin(e.status === 401 ? "That token is not accepted." : e.message);
  }
});

document.getElementById("logout").addEventListener("click", () => {
  setToken(null);
  showLogin();
});

window.addEventListener("hashchange", route);

if (token()) {
  signIn(token()).then(start, () => showLogin("Your session has ended: sign in again."));
} else {
  showLogin();
}
