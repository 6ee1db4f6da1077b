// HTTP access to the station (DESIGN section 6). The only way the page talks to it.
//
// Mutating requests carry `Authorization: Bearer TOKEN` once a token is known;
// a 401 asks the operator for the token once (through `askToken`) and retries.

const TOKEN_KEY = "station.token";

/** An error answer of the station: `{"error": {"code", "message", "hint"}}`. */
export class ApiError extends Error {
  constructor(status, code, message, hint) {
    super(message);
    this.status = status;
    this.code = code;
    this.hint = hint || "";
  }
}

let askToken = async () => null;

/** Install the function that asks the operator for the token (returns it or null). */
export function setTokenPrompt(fn) {
  askToken = fn;
}

function token() {
  try {
    return sessionStorage.getItem(TOKEN_KEY) || "";
  } catch {
    return "";
  }
}

function saveToken(value) {
  try {
    sessionStorage.setItem(TOKEN_KEY, value);
  } catch {
    /* private mode: keep it for this request only */
  }
}

async function errorFrom(resp) {
  let body = null;
  try {
    body = await resp.json();
  } catch {
    /* not JSON */
  }
  const err = body && (body.error || body.detail);
  if (err && typeof err === "object" && !Array.isArray(err)) {
    return new ApiError(resp.status, err.code || String(resp.status), err.message || resp.statusText, err.hint);
  }
  if (Array.isArray(err)) {
    // FastAPI's validation list
    const text = err.map((e) => `${(e.loc || []).slice(1).join(".")}: ${e.msg}`).join("; ");
    return new ApiError(resp.status, "invalid_request", text || "the station refused the request");
  }
  if (typeof err === "string") return new ApiError(resp.status, String(resp.status), err);
  return new ApiError(resp.status, String(resp.status), `the station answered ${resp.status} ${resp.statusText}`);
}

/**
 * One request. `body` is sent as JSON. Returns the parsed JSON (or null for an
 * empty answer). Throws ApiError for HTTP errors, with code "network" when the
 * station cannot be reached at all.
 */
export async function request(method, path, body = undefined, { retried = false } = {}) {
  const headers = { Accept: "application/json" };
  const mutating = method !== "GET" && method !== "HEAD";
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (mutating && token()) headers.Authorization = `Bearer ${token()}`;
  let resp;
  try {
    resp = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      cache: "no-store",
    });
  } catch (exc) {
    throw new ApiError(0, "network", "the station does not answer", "check that `station serve` is running, then reload this page");
  }
  if (resp.status === 401 && retried) saveToken(""); // that token was wrong: ask again next time
  if (resp.status === 401 && !retried) {
    const given = await askToken();
    if (given) {
      saveToken(given);
      return request(method, path, body, { retried: true });
    }
  }
  if (!resp.ok) throw await errorFrom(resp);
  const text = await resp.text();
  if (!text) return null;
  try {
    return JSON.parse(text);
  } catch {
    return text;
  }
}

export const get = (path) => request("GET", path);
export const post = (path, body) => request("POST", path, body === undefined ? {} : body);

/** GET that answers null on 404 (an optional endpoint, or a result not there yet). */
export async function getOptional(path) {
  try {
    return await get(path);
  } catch (exc) {
    if (exc instanceof ApiError && (exc.status === 404 || exc.status === 409)) return null;
    throw exc;
  }
}
