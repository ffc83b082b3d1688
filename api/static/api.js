// The HTTP API as the dashboard uses it: the bearer token kept for this browser tab
// (sessionStorage), JSON requests, and the API's error body turned into an Error.

const TOKEN_KEY = "foldcell.token";

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

export async function api(path, { method = "GET", body, raw = false } = {}) {
  const headers = { Authorization: `Bearer ${token() ?? ""}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(path, {
    method, headers, body: body === undefined ? undefined : JSON.stringify(body),
  });
  if (!response.ok) {
    let code = "http_error";
    let message = `${method} ${path}: HTTP ${response.status}`;
    try {
      const err = (await response.json()).error;
      if (err) { code = err.code; message = err.message; }
    } catch { /* not JSON: keep the status line */ }
    throw new ApiError(response.status, code, message);
  }
  if (raw) return response;
  return response.json();
}

// An artifact (an image) fetched with the token in the header, as an object URL: the
// token never goes into an <img src>, where it would end up in logs and history.
const blobCache = new Map();

export async function artifactUrl(url) {
  if (!blobCache.has(url)) {
    blobCache.set(url, api(url, { raw: true })
      .then((r) => r.blob())
      .then((b) => URL.createObjectURL(b))
      .catch((e) => { blobCache.delete(url); throw e; }));
  }
  return blobCache.get(url);
}

export function forgetArtifacts() {
  for (const p of blobCache.values()) p.then((u) => URL.revokeObjectURL(u), () => {});
  blobCache.clear();
}
