// The REST client: same-origin cookie auth, the CSRF header on every write, errors as ApiError with field messages.

export const API = "/api/v1";
const UNSAFE = new Set(["POST", "PUT", "PATCH", "DELETE"]);

export class ApiError extends Error {
  constructor(status, detail) {
    super(ApiError.text(status, detail));
    this.status = status;
    this.detail = detail;
    /** {"params.tare_s": "Input should be less than or equal to 30", ...} for 422 answers */
    this.fields = {};
    if (Array.isArray(detail)) {
      for (const e of detail) {
        const loc = (e.loc || []).filter((p, i) => !(i === 0 && (p === "body" || p === "query")));
        const key = loc.join(".") || "_";
        this.fields[key] = this.fields[key] ? `${this.fields[key]}; ${e.msg}` : e.msg;
      }
    }
  }

  static text(status, detail) {
    if (typeof detail === "string") return detail;
    if (Array.isArray(detail)) return detail.map((e) => `${(e.loc || []).slice(1).join(".")}: ${e.msg}`).join("; ");
    return `request failed (HTTP ${status})`;
  }
}

export function cookie(name) {
  const m = document.cookie.match(new RegExp(`(?:^|;\\s*)${name}=([^;]*)`));
  return m ? decodeURIComponent(m[1]) : "";
}

const listeners = { unauthorized: [], activity: [] };
export function onApi(event, fn) {
  listeners[event].push(fn);
}

/** Wall time (ms) of the last answered request: the server slides its idle timeout on each one. */
export let lastServerTouchMs = 0;

export async function api(method, path, body, { allow401 = false } = {}) {
  const headers = { Accept: "application/json" };
  const init = { method, headers, credentials: "same-origin", cache: "no-store" };
  if (body instanceof FormData) {
    init.body = body; // multipart upload: the browser sets the boundary
  } else if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  if (UNSAFE.has(method)) headers["X-CSRF-Token"] = cookie("rehabloop_csrf");
  let res;
  try {
    res = await fetch(API + path, init);
  } catch (err) {
    throw new ApiError(0, `the service cannot be reached (${err.message}); check the network`);
  }
  lastServerTouchMs = Date.now();
  if (res.status === 204) return null;
  const type = res.headers.get("content-type") || "";
  const data = type.includes("json") ? await res.json().catch(() => null) : await res.text();
  if (!res.ok) {
    const err = new ApiError(res.status, data && data.detail !== undefined ? data.detail : data);
    if (res.status === 401 && !allow401) for (const fn of listeners.unauthorized) fn(err);
    throw err;
  }
  return data;
}

export const get = (path, opts) => api("GET", path, undefined, opts);
export const post = (path, body, opts) => api("POST", path, body === undefined ? {} : body, opts);
export const patch = (path, body) => api("PATCH", path, body);
