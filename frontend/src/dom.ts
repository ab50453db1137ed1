// A few DOM helpers: enough to build the panel without a framework.

type Attrs = Record<string, string | number | boolean | EventListener | undefined>;

export function h<K extends keyof HTMLElementTagNameMap>(
  tag: K,
  attrs: Attrs = {},
  ...children: (Node | string | null | undefined)[]
): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === false) continue;
    if (typeof v === "function") el.addEventListener(k.replace(/^on/, ""), v);
    else if (k === "class") el.className = String(v);
    else if (k in el && typeof Reflect.get(el, k) !== "function" && !k.startsWith("data-") && !k.startsWith("aria-"))
      Reflect.set(el, k, v);
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children) if (c !== null && c !== undefined) el.append(c);
  return el;
}

export function byId<T extends HTMLElement = HTMLElement>(id: string): T {
  const el = document.getElementById(id);
  if (!el) throw new Error(`#${id} missing from the page`);
  return el as T;
}

let toastTimer: number | undefined;

/** A short message at the top: what was applied, or what the server refused and why. */
export function toast(text: string, kind: "ok" | "error" = "ok"): void {
  const el = byId("toast");
  el.textContent = text;
  el.dataset.kind = kind;
  el.hidden = false;
  window.clearTimeout(toastTimer);
  toastTimer = window.setTimeout(() => (el.hidden = true), kind === "error" ? 8000 : 3500);
}

/** A number with a fixed count of decimals and its unit ("0.123 rad"); "—" when missing. */
export function fmt(v: number | null | undefined, digits: number, unit = ""): string {
  if (v === null || v === undefined || !Number.isFinite(v)) return "—";
  return `${v.toFixed(digits)}${unit ? ` ${unit}` : ""}`;
}

/**
 * `fn` at most once at a time: a call while it runs is answered by one more run after it, and every
 * call meanwhile shares that one. A view refreshed on each server event otherwise piles up requests
 * (a queue or calibration event per step: five overlays of one campaign drawn at once, each fetching
 * every run's signals) and an older answer can land after a newer one.
 */
export function coalesce(fn: () => Promise<void>): () => Promise<void> {
  let current: Promise<void> | null = null;
  let next: Promise<void> | null = null;
  const start = (): Promise<void> => {
    const run: Promise<void> = fn().finally(() => {
      if (current === run) current = null;
    });
    current = run;
    return run;
  };
  return () => {
    if (!current) return start();
    next ??= current
      .catch(() => undefined)
      .then(() => {
        next = null;
        return start();
      });
    return next;
  };
}
