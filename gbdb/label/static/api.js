// The server's JSON API. The token travels in the cookie the token URL set, so requests carry no
// secret of their own; every answer other than 2xx becomes an ApiError with the server's message.

export class ApiError extends Error {
  constructor(status, body) {
    super(body && body.error ? body.error : `the server answered ${status}`);
    this.status = status;
    this.body = body || {};
  }
}

async function call(method, url, body) {
  const init = { method, credentials: "same-origin", headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(url, init);
  } catch (err) {
    throw new ApiError(0, { error: "the gbdb label server is not running (was it stopped?)" });
  }
  let data = null;
  try {
    data = await response.json();
  } catch (err) {
    data = null;
  }
  if (!response.ok) throw new ApiError(response.status, data);
  return data;
}

export const api = {
  list: () => call("GET", "/api/exemplars"),
  exemplar: (id) => call("GET", `/api/exemplars/${id}`),
  defaultMasks: (id, joints) => call("POST", `/api/exemplars/${id}/default-masks`, { joints }),
  save: (id, labels) => call("PUT", `/api/exemplars/${id}/labels`, labels),
  suggestion: (id) => call("GET", `/api/exemplars/${id}/suggestion`),
};
