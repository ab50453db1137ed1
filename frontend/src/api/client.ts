// The REST client: typed from the server's OpenAPI schema (schema.d.ts, generated), with
// the control lease carried in X-Lease on every request once taken.
import createClient, { type Middleware } from "openapi-fetch";
import type { Readable } from "openapi-typescript-helpers";
import type { components, paths } from "./schema";

export type Schemas = components["schemas"];
/** A schema as an answer carries it (openapi-fetch reads a JSON tuple as an array). */
export type Answer<T> = Readable<T>;
/** A controller preset's name, as the server lists them. */
export type ControllerName = Schemas["PresetPublic"]["name"];
/** A live plan, as POST /api/experiments takes it (defaults left out are the server's). */
export type PlanIn = Schemas["ExperimentCreate"]["plan"];
export type PlanKind = PlanIn["kind"];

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
  if (!isErrorPublic(error)) return String(error);
  return typeof error.detail === "string" ? error.detail : (error.detail?.message ?? JSON.stringify(error.detail));
}

function isErrorPublic(error: unknown): error is Schemas["ErrorPublic"] {
  return !!error && typeof error === "object" && "detail" in error;
}

/** The option of a select that was built from `options`, typed (the DOM only knows strings). */
export function chosen<T extends string>(select: HTMLSelectElement, options: readonly T[]): T {
  const value = options.find((o) => o === select.value);
  if (value === undefined) throw new Error(`${select.id}: ${select.value} is not one of ${options.join(", ")}`);
  return value;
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
