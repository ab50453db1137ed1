// The REST client: typed from the server's OpenAPI schema (schema.d.ts, generated), with
// the control lease carried in X-Lease on every request once taken.
import createClient, { type Middleware } from "openapi-fetch";
import type { components, paths } from "./schema";

export type Schemas = components["schemas"];

const LEASE_KEY = "softarm.lease";
let leaseId: string | null = sessionStorage.getItem(LEASE_KEY);

export function currentLeaseId(): string | null {
  return leaseId;
}

export function setLeaseId(id: string | null): void {
  leaseId = id;
  if (id) sessionStorage.setItem(LEASE_KEY, id);
  else sessionStorage.removeItem(LEASE_KEY);
}

const leaseHeader: Middleware = {
  onRequest({ request }) {
    if (leaseId) request.headers.set("X-Lease", leaseId);
    return request;
  },
};

/** Same origin: the token travels in the cookie that `/?token=…` set. */
export const api = createClient<paths>({ baseUrl: window.location.origin, credentials: "same-origin" });
api.use(leaseHeader);

/** The server's error detail as one line (it names the field and what is allowed). */
export function errorText(error: unknown): string {
  if (error && typeof error === "object" && "detail" in error) {
    const detail = (error as { detail: unknown }).detail;
    if (typeof detail === "string") return detail;
    if (detail && typeof detail === "object" && "message" in detail) return String((detail as { message: unknown }).message);
    return JSON.stringify(detail);
  }
  return String(error);
}

/** Throw an Error carrying the HTTP status and the server's detail when a call failed. */
export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly detail: unknown,
  ) {
    super(`${status}: ${errorText(detail)}`);
  }
}

export function must<T>(result: { data?: T; error?: unknown; response: Response }): T {
  if (result.error !== undefined || result.data === undefined) {
    throw new ApiError(result.response.status, result.error ?? { detail: result.response.statusText });
  }
  return result.data;
}
