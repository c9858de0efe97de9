// The daemon's public REST API and its event stream, as this page uses them (nothing else is fetched).
// The API key, where the daemon needs one, is kept for this browser tab only (sessionStorage) and sent
// as X-API-Key with every change; reading needs no key.

const KEY_STORAGE = "piezod.apiKey";

export class ApiError extends Error {
  /** status 0: the daemon did not answer. detail: the API's sentence; field: the request field it names. */
  constructor(status, detail, field = null) {
    super(detail);
    this.status = status;
    this.detail = detail;
    this.field = field;
  }
}

const listeners = new Set();

export const api = {
  keyRequired: false,
  estopNeedsKey: false, // the daemon may let anyone stop its robots ([daemon] estop_needs_key = false)
  version: "",
  get key() {
    return sessionStorage.getItem(KEY_STORAGE);
  },
  setKey(key) {
    if (key) sessionStorage.setItem(KEY_STORAGE, key);
    else sessionStorage.removeItem(KEY_STORAGE);
    listeners.forEach((f) => f());
  },
  /** May this page change anything now? (no key needed, or one entered) */
  canChange() {
    return !this.keyRequired || Boolean(this.key);
  },
  canEstop() {
    return !this.estopNeedsKey || this.canChange();
  },
  onAccessChange(f) {
    listeners.add(f);
  },
  get(path, options) {
    return request("GET", path, undefined, options);
  },
  post(path, body, options) {
    return request("POST", path, body, options);
  },
  delete(path, options) {
    return request("DELETE", path, undefined, options);
  },
};

async function request(method, path, body, { signal, keepalive = false } = {}) {
  const headers = { Accept: "application/json" };
  if (method !== "GET" && api.key) headers["X-API-Key"] = api.key;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, {
      method, headers, signal, keepalive, body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (err) {
    if (err.name === "AbortError") throw err;
    throw new ApiError(0, `piezod does not answer (${err.message})`);
  }
  const type = response.headers.get("content-type") || "";
  let data = null;
  if (type.includes("json")) {
    try {
      data = await response.json();
    } catch (err) {
      if (err.name === "AbortError") throw err;
      throw new ApiError(response.status, `the answer to ${method} ${path} is not JSON (${err.message})`);
    }
  } else {
    data = await response.text();
  }
  if (!response.ok) {
    const detail = data && typeof data === "object" ? data.detail : String(data || response.statusText);
    const error = new ApiError(response.status, detail || `${response.status} ${response.statusText}`,
      data && typeof data === "object" ? data.field : null);
    if (response.status === 401 && api.key) api.setKey(null); // a wrong key: ask again rather than resend it
    throw error;
  }
  return data;
}

/**
 * GET /v1/events as Server-Sent Events; the browser reconnects by itself (with Last-Event-ID).
 * handlers: {job, progress, robot, replan, state(text, ok), resync()}.
 */
export function watchEvents(handlers) {
  const source = new EventSource("/v1/events");
  let opened = false;
  source.onopen = () => {
    handlers.state?.("live", true);
    if (opened) handlers.resync?.(); // events may have been missed beyond the backlog
    opened = true;
  };
  source.onerror = () => handlers.state?.(source.readyState === EventSource.CLOSED ? "disconnected" : "reconnecting…", false);
  for (const kind of ["job", "progress", "robot", "replan"]) {
    source.addEventListener(kind, (message) => {
      let event;
      try {
        event = JSON.parse(message.data);
      } catch {
        return; // not ours
      }
      if (event.dropped_before) handlers.resync?.(); // this page fell behind: what it shows may be stale
      handlers[kind]?.(event);
    });
  }
  return source;
}
