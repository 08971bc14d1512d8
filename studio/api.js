// The daemon's HTTP API as the studio calls it: JSON requests carrying the bearer token the
// user gave (kept for this tab's session only), and Server-Sent Events read through fetch,
// because EventSource cannot send a token.

const TOKEN_KEY = 'spaghetti-token';

/** A refused request: the status and the API's JSON error body. */
export class ApiError extends Error {
  constructor(status, body) {
    const where = body.line ? ` (line ${body.line}${body.column ? `, column ${body.column}` : ''})` : '';
    super(`${body.error ?? `HTTP ${status}`}${where}`);
    this.status = status;
    this.body = body;
  }
}

let unauthorized = () => {};

/** Calls `f` whenever the daemon asks for a token (401). */
export function whenUnauthorized(f) {
  unauthorized = f;
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
}

function headers(extra = {}) {
  const token = sessionStorage.getItem(TOKEN_KEY);
  return token ? { ...extra, Authorization: `Bearer ${token}` } : extra;
}

async function refusal(response) {
  if (response.status === 401) unauthorized();
  let body;
  try {
    body = await response.json();
  } catch {
    body = { error: `HTTP ${response.status} ${response.statusText}` };
  }
  return new ApiError(response.status, body);
}

/** One request; resolves to the Response, rejects with an ApiError unless it is 2xx. */
export async function request(method, path, body) {
  const init = { method, headers: headers() };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  if (!response.ok) throw await refusal(response);
  return response;
}

export const getJson = async (path) => (await request('GET', path)).json();
export const postJson = async (path, body) => (await request('POST', path, body ?? {})).json();
export const getBytes = async (path) => (await request('GET', path)).arrayBuffer();

/** A `blob:` URL for a download that needs the token (images, files to save). */
export async function blobUrl(path) {
  return URL.createObjectURL(await (await request('GET', path)).blob());
}

function parseEvent(block) {
  const event = { id: null, kind: 'message', data: null };
  for (const line of block.split('\n')) {
    if (line.startsWith(':')) continue;
    const colon = line.indexOf(':');
    const field = colon < 0 ? line : line.slice(0, colon);
    const value = colon < 0 ? '' : line.slice(colon + 1).replace(/^ /, '');
    if (field === 'id') event.id = Number(value);
    else if (field === 'event') event.kind = value;
    else if (field === 'data') event.data = event.data === null ? value : `${event.data}\n${value}`;
  }
  return event;
}

/**
 * Follows the event stream at `path` (from event `after`, or from now when null), calling
 * `onEvent(kind, event)` for each and `onOpen()` once connected. A stream the daemon ends
 * calls `onEnd` when given (a job's stream ends with the job); otherwise, and after a dropped
 * connection, it reconnects from the last event seen. Returns the function that stops it.
 */
export function follow(path, after, onEvent, { onEnd, onOpen } = {}) {
  const controller = new AbortController();
  let last = after;
  const run = async () => {
    while (!controller.signal.aborted) {
      try {
        const url = last === null ? path : `${path}${path.includes('?') ? '&' : '?'}after=${last}`;
        const response = await fetch(url, {
          headers: headers({ Accept: 'text/event-stream' }),
          signal: controller.signal,
        });
        if (!response.ok) throw await refusal(response);
        onOpen?.();
        const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
        let buffer = '';
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buffer += value.replaceAll('\r\n', '\n');
          let end;
          while ((end = buffer.indexOf('\n\n')) >= 0) {
            const event = parseEvent(buffer.slice(0, end));
            buffer = buffer.slice(end + 2);
            if (event.id !== null) last = event.id;
            if (event.data !== null) onEvent(event.kind, JSON.parse(event.data));
          }
        }
        if (onEnd) {
          onEnd();
          return;
        }
      } catch (e) {
        if (controller.signal.aborted || (e instanceof ApiError && e.status < 500)) return;
      }
      await new Promise((resolve) => setTimeout(resolve, 1000));
    }
  };
  run();
  return () => controller.abort();
}
