// Facts from the server, not copies: each field's label, unit and default as the server's OpenAPI
// schema states them (app/units.py puts `title` and `x-unit` there), loaded once.

interface Property {
  title?: string;
  "x-unit"?: string;
  "x-preferred"?: unknown;
  default?: unknown;
  const?: unknown;
}
interface Component {
  properties?: Record<string, Property>;
}

let components: Record<string, Component> = {};
let loading: Promise<void> | null = null;

/** Load the schema (once; later calls wait for the same load). A failure leaves names as labels. */
export function loadFacts(): Promise<void> {
  loading ??= (async () => {
    try {
      const r = await fetch("/openapi.json", { credentials: "same-origin" });
      if (!r.ok) throw new Error(String(r.status));
      components =
        ((await r.json()) as { components?: { schemas?: Record<string, Component> } }).components?.schemas ?? {};
    } catch {
      loading = null; // the server was down: the next call tries again
    }
  })();
  return loading;
}

export interface FieldFacts {
  label: string;
  unit: string;
}

/** A field of a server model (e.g. "RunMetrics", "rise_time_s"): its label and unit. */
export function fieldFacts(model: string, field: string): FieldFacts {
  const p = components[model]?.properties?.[field];
  return { label: p?.title ?? field, unit: p?.["x-unit"] ?? "" };
}

/** "label (unit)", or the label alone for a pure number. */
export function fieldLabel(model: string, field: string, unit?: string): string {
  const f = fieldFacts(model, field);
  const u = unit ?? f.unit;
  return u ? `${f.label} (${u})` : f.label;
}

export interface PlanField extends FieldFacts {
  key: string;
  /** The server's default: a number, or a list (of numbers, or of [time, value] pairs). */
  default: unknown;
}

/** A plan kind's fields (all but `kind`), as the server's plan model states them; duration last. */
export function planFields(kind: string): PlanField[] {
  const model = Object.values(components).find(
    (c) => c.properties?.kind?.const === kind || c.properties?.kind?.default === kind,
  );
  const props = Object.entries(model?.properties ?? {}).filter(([key]) => key !== "kind");
  props.sort(([a], [b]) => Number(a === "duration_s") - Number(b === "duration_s"));
  return props.map(([key, p]) => ({ key, label: p.title ?? key, unit: p["x-unit"] ?? "", default: p.default }));
}

/** A field's default as the server's schema states it, or the value it proposes for a required
 * field (`x-preferred`); undefined: neither. */
export function fieldDefault(model: string, field: string): unknown {
  const p = components[model]?.properties?.[field];
  return p?.default ?? p?.["x-preferred"];
}
