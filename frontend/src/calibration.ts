// Calibration: the model in force and the profiles on disk; one profile's parameters with their
// intervals and fit figures against the model in force, and its model drawn against its runs; Apply (PUT /api/calibration, gated: an
// unstable verdict can be forced, any other refusal is shown); the server-side identification
// sequence with its progress, abort and result.
import { type Answer, api, currentLeaseId, errorText, must, type Schemas } from "./api/client";
import { coalesce, fmt, h, toast } from "./dom";
import { jointQuery } from "./joint";
import { FitPlots } from "./fitplot";

type Summary = Schemas["CalibrationSummary"];
type Profile = Answer<Schemas["CalibrationProfilePublic"]>;
type Verdict = Answer<Schemas["StabilityPublic"]>;
/** One identified parameter (a profile's, or identify's answer): value, standard error, 95 % interval. */
interface Param {
  value: number;
  stderr?: number | null;
  ci95?: readonly number[] | null;
}

/** What a fit gives and the panel shows: a profile's, or the sequence's identify answer. */
export interface Fit {
  params: Record<string, Param>;
  fit_pct?: Record<string, number | null>;
  validation_fit_pct?: Record<string, number | null> | null;
  warnings?: string[];
  /** Each parameter's unit, as the server states it ("": a pure number). */
  units?: Record<string, string>;
}

type SequenceJob = Answer<Schemas["CalibrationJobPublic"]>;

/** identify's answer in a finished sequence's job, as the parameter table reads it (null: none). */
function asFit(result: Record<string, unknown> | null): Fit | null {
  const params = result?.params;
  return result && params && typeof params === "object" ? (result as unknown as Fit) : null;
}

/** The parameters compared with the model in force, in the paper's order. */
const MODEL_KEYS = ["A", "B", "C", "D", "J", "T_C", "K_C"] as const;
const CHANNELS: Record<string, string> = { angle_rad: "angle φ", dp_kgcm2: "Δp" };
const SEQUENCE_POLL_MS = 1000;

/** A number to `digits` significant digits with its unit ("-2.345e+4 N/m", "0.1700 s"); "—" when missing. */
export function sig(v: number | null | undefined, digits: number, unit = ""): string {
  if (v === null || v === undefined || !Number.isFinite(v)) return "—";
  const a = Math.abs(v);
  const text = a === 0 || (a >= 1e-3 && a < 1e5) ? String(Number(v.toPrecision(digits))) : v.toExponential(digits - 1);
  return `${text}${unit ? ` ${unit}` : ""}`;
}

/** Per channel fit % as "angle φ 97.1 %, Δp 99.0 %" ("—" for none). */
function fits(table: Record<string, number | null> | null | undefined): string {
  const entries = Object.entries(table ?? {});
  return entries.length ? entries.map(([ch, pct]) => `${CHANNELS[ch] ?? ch} ${fmt(pct, 1, "%")}`).join(", ") : "—";
}

/** The parameters of a fit: value, standard error, 95 % interval, and against the model in force. */
export function paramTable(fit: Fit, inForce: Record<string, number> | null, id: string): HTMLElement {
  const known = new Set<string>(MODEL_KEYS);
  // The model's first, in the paper's order, then the others as the fit gives them (sort is stable).
  const rank = (k: string) => (known.has(k) ? MODEL_KEYS.findIndex((m) => m === k) : MODEL_KEYS.length);
  const params = Object.entries(fit.params).sort(([a], [b]) => rank(a) - rank(b));
  const head = h(
    "tr",
    {},
    ...["parameter", "unit", "value", "std. error", "95 % interval", "in force", "difference"].map((c) =>
      h("th", { scope: "col" }, c),
    ),
  );
  const rows = params.map(([name, p]) => {
    const ref = known.has(name) ? inForce?.[name] : undefined;
    const diffPct = ref !== undefined && ref !== 0 ? (100 * (p.value - ref)) / Math.abs(ref) : null;
    const ci = p.ci95?.length === 2 ? `[${sig(p.ci95[0], 4)}, ${sig(p.ci95[1], 4)}]` : "—";
    return h(
      "tr",
      { "data-param": name },
      h("th", { scope: "row", class: "key" }, name),
      h("td", { "data-col": "unit", class: "unit" }, fit.units?.[name] ?? "—"),
      h("td", { "data-col": "value" }, sig(p.value, 4)),
      h("td", { "data-col": "stderr" }, sig(p.stderr, 2)),
      h("td", { "data-col": "ci95" }, ci),
      h("td", { "data-col": "in_force" }, sig(ref, 4)),
      h(
        "td",
        { "data-col": "diff_pct", class: diffPct !== null && Math.abs(diffPct) >= 10 ? "big-diff" : "" },
        diffPct === null ? "—" : `${diffPct >= 0 ? "+" : ""}${fmt(diffPct, 1, "%")}`,
      ),
    );
  });
  const warnings = fit.warnings ?? [];
  return h(
    "div",
    { class: "cal-fit", id },
    h(
      "div",
      { class: "row" },
      h("span", { "data-fit": "fit" }, `fit: ${fits(fit.fit_pct)}`),
      h("span", { "data-fit": "validation" }, `validation fit: ${fits(fit.validation_fit_pct)}`),
    ),
    h(
      "div",
      { class: "table-wrap" },
      h("table", { class: "runs cal-params" }, h("thead", {}, head), h("tbody", {}, ...rows)),
    ),
    warnings.length
      ? h("ul", { class: "warnings", "aria-label": "warnings" }, ...warnings.map((w) => h("li", {}, w)))
      : h("p", { class: "muted" }, "no warnings"),
  );
}

/** The analysis's verdict in a line (as the controller editor says it). */
function verdictText(a: Verdict | null | undefined): string {
  if (!a) return "the analysis found no verdict";
  return `${a.stable ? "stable" : "UNSTABLE"} by ${a.hurwitz_minors?.length ? `Hurwitz (${a.hurwitz_minors.length} minors)` : "the closed-loop poles"}; least damping ζ = ${fmt(a.damping_min, 3)}; ${a.poles.length} poles`;
}

export class CalibrationPanel {
  private profiles: Summary[] = [];
  private inForce: Schemas["CalibrationInForce"] | null = null;
  private selected: Profile | null = null;
  private opening = 0; // open() calls so far: an answer to an older one is not shown
  private sequenceTimer: number | undefined;
  private readonly inForceText = h("strong", { id: "cal-in-force" }, "…");
  private readonly table = h("table", { class: "runs", id: "cal-table" });
  private readonly detail = h("div", { id: "cal-detail", class: "card", hidden: true });
  private readonly fitPlots = new FitPlots();
  private readonly refusal = h("div", { id: "cal-refusal", class: "refusal", role: "alert", hidden: true });
  private readonly rig = h("input", {
    id: "cal-rig",
    value: "rig",
    pattern: "[A-Za-z0-9][A-Za-z0-9._\\-]{0,63}",
    "aria-label": "rig name",
  });
  private readonly seqApply = h("input", { type: "checkbox", id: "cal-seq-apply" });
  private readonly seqQuick = h("input", { type: "checkbox", id: "cal-seq-quick" });
  private readonly seqStart = h(
    "button",
    { id: "cal-seq-start", class: "primary", onclick: () => void this.startSequence() },
    "Run calibration sequence",
  );
  private readonly seqAbort = h(
    "button",
    { id: "cal-seq-abort", disabled: true, onclick: () => void this.abortSequence() },
    "Abort",
  );
  private readonly seqProgress = h("progress", {
    id: "cal-seq-progress",
    max: 1,
    value: 0,
    "aria-label": "sequence progress",
  });
  private readonly seqStatus = h("span", { id: "cal-seq-status", class: "muted", "aria-live": "polite" }, "idle");
  private readonly seqResult = h("div", { id: "cal-seq-result" });
  /** Called when the model in force changes (main refreshes what depends on it). */
  onInForce: () => void = () => {};

  constructor(root: HTMLElement) {
    root.append(
      h(
        "div",
        { class: "row" },
        h("h2", {}, "Calibration"),
        h("span", {}, "in force: ", this.inForceText),
        h(
          "button",
          { id: "cal-paper", title: "put the paper's model back in force", onclick: () => void this.apply(null) },
          "Use the paper's model",
        ),
        h("button", { id: "cal-refresh", onclick: () => void this.refresh() }, "Refresh"),
      ),
      h("div", { class: "table-wrap short" }, this.table),
      this.refusal,
      this.detail,
      h(
        "div",
        { class: "card", id: "cal-sequence" },
        h("h2", {}, "Identification sequence"),
        h(
          "p",
          { class: "muted" },
          "Runs the identification plans on the rig live (PCU steps, multisine, static ladder), fits the model and writes a profile. Needs the lease; the joint moves.",
        ),
        h(
          "div",
          { class: "row" },
          h("label", {}, "rig ", this.rig),
          h("label", {}, this.seqApply, " apply when done"),
          h("label", { title: "shorter plans: a try-out, less accurate" }, this.seqQuick, " quick"),
        ),
        h("div", { class: "row" }, this.seqStart, this.seqAbort, this.seqProgress, this.seqStatus),
        this.seqResult,
      ),
    );
  }

  /** The model in force, the profiles, and the sequence's state. One at a time (`coalesce`). */
  readonly refresh = coalesce(() => this.refreshNow());

  private async refreshNow(): Promise<void> {
    const [inForce, profiles] = await Promise.all([
      api.GET("/api/calibration", { params: jointQuery() }),
      api.GET("/api/calibrations"),
    ]);
    this.inForce = inForce.data ?? null;
    this.profiles = must(profiles);
    this.renderInForce();
    this.renderTable();
    if (this.selected) this.renderDetail();
    await this.pollSequence();
  }

  private renderInForce(): void {
    const id = this.inForce?.calibration ?? null;
    this.inForceText.textContent = this.inForce ? (id ?? "paper's model") : "unknown (control process down)";
    this.inForceText.dataset.profile = id ?? "";
  }

  private renderTable(): void {
    const current = this.inForce?.calibration ?? null;
    const head = h(
      "tr",
      {},
      ...["profile (created, UTC)", "rig", "runs", "fit φ (%)", "validation φ (%)", "fit Δp (%)", ""].map((c) =>
        h("th", { scope: "col" }, c),
      ),
    );
    const rows = this.profiles.map((p) =>
      h(
        "tr",
        {
          "data-profile": p.id,
          "aria-selected": String(p.id === this.selected?.id),
          class: p.id === current ? "in-force" : "",
        },
        h(
          "td",
          { "data-col": "id", title: `created ${p.created_utc}, softarm ${p.software_version}` },
          p.id,
          p.id === current ? h("span", { class: "badge" }, "in force") : null,
        ),
        h("td", { "data-col": "rig" }, p.rig),
        h("td", {}, String(p.runs.length)),
        h("td", {}, fmt(p.fit_pct.angle_rad, 1)),
        h("td", {}, fmt(p.validation_fit_pct?.angle_rad, 1)),
        h("td", {}, fmt(p.fit_pct.dp_kgcm2, 1)),
        h(
          "td",
          {},
          h(
            "button",
            { "data-open": p.id, "aria-label": `open profile ${p.id}`, onclick: () => void this.open(p.id) },
            "Open",
          ),
        ),
      ),
    );
    this.table.replaceChildren(
      h("thead", {}, head),
      h(
        "tbody",
        {},
        ...(rows.length
          ? rows
          : [
              h(
                "tr",
                {},
                h(
                  "td",
                  { colspan: 7, class: "muted" },
                  "no profiles yet: run the sequence below, or `softarm calibrate`",
                ),
              ),
            ]),
      ),
    );
  }

  async open(id: string): Promise<void> {
    const opening = ++this.opening; // the newest click wins, whichever answer comes back first
    const profile = must(await api.GET("/api/calibrations/{profile_id}", { params: { path: { profile_id: id } } }));
    if (opening !== this.opening) return; // another profile was opened meanwhile
    this.selected = profile;
    this.refusal.hidden = true;
    this.renderTable();
    this.renderDetail();
    this.fitPlots.clear("simulating the model on the profile's runs…");
    const fit = await api.GET("/api/calibrations/{profile_id}/fit", { params: { path: { profile_id: id } } });
    if (opening !== this.opening) return;
    if (fit.data) this.fitPlots.show(fit.data);
    else this.fitPlots.clear(`no fit to draw: ${errorText(fit.error)}`);
  }

  private renderDetail(): void {
    const p = this.selected;
    if (!p) return;
    const inForce = this.inForce?.calibration === p.id;
    this.detail.hidden = false;
    this.detail.dataset.profile = p.id;
    this.detail.replaceChildren(
      h(
        "div",
        { class: "row" },
        h("h2", {}, `Profile ${p.id}`),
        h(
          "span",
          { class: "muted" },
          `rig ${p.rig ?? "rig"} · softarm ${p.software_version ?? "?"} · runs ${p.runs.join(", ") || "—"}${p.validation_runs?.length ? ` · validation ${p.validation_runs.join(", ")}` : ""}`,
        ),
      ),
      paramTable(p, this.inForce?.model ?? null, "cal-params"),
      this.fitPlots.el,
      h(
        "div",
        { class: "row" },
        h(
          "button",
          { id: "cal-apply", class: "primary", disabled: inForce, onclick: () => void this.apply(p.id) },
          inForce ? "In force" : "Apply",
        ),
        h(
          "span",
          { class: "muted" },
          "compared with the model in force; Apply judges the controllers on this model first",
        ),
      ),
    );
  }

  /** Put a profile (null: the paper's model) in force; a gate refusal shows the verdict and offers force. */
  private async apply(id: string | null, force = false): Promise<void> {
    const r = await api.PUT("/api/calibration", { params: jointQuery(), body: { profile_id: id, force } });
    const what = id ?? "the paper's model";
    if (r.error || !r.data) {
      const detail = r.error?.detail;
      const status = r.response.status;
      const message = typeof detail === "object" && detail ? detail.message : errorText(r.error);
      this.refusal.replaceChildren(
        h("div", { id: "cal-refusal-text" }, `${what} not put in force (${status}): ${message}${leaseHint(status)}`),
        ...(typeof detail === "object" && detail
          ? [
              h(
                "div",
                { id: "cal-refusal-verdict", class: "verdict", "data-kind": "bad" },
                `${detail.controller} on this model (the active controller, pi-mbpi and pi-mbpi-adaptive are judged): ${verdictText(detail.analysis)}`,
              ),
              h("button", { id: "cal-force", onclick: () => void this.apply(id, true) }, "Apply anyway"),
            ]
          : []),
      );
      this.refusal.hidden = false;
      return;
    }
    this.refusal.hidden = true;
    this.inForce = r.data;
    toast(`${what} in force${force ? " (forced)" : ""}`);
    this.renderInForce();
    this.renderTable();
    this.renderDetail();
    this.onInForce();
  }

  private async startSequence(): Promise<void> {
    const body = { rig: this.rig.value.trim(), apply: this.seqApply.checked, quick: this.seqQuick.checked };
    const r = await api.POST("/api/calibration/sequence", { params: jointQuery(), body });
    if (r.error || !r.data)
      return toast(`calibration sequence: ${errorText(r.error)}${leaseHint(r.response.status)}`, "error");
    toast(`calibration sequence started (${r.data.steps} runs)`);
    this.seqResult.replaceChildren();
    delete this.seqResult.dataset.profile;
    this.showSequence(r.data);
    this.scheduleSequencePoll();
  }

  private async abortSequence(): Promise<void> {
    const r = await api.DELETE("/api/calibration/sequence", {});
    if (r.error) toast(`abort: ${errorText(r.error)}${leaseHint(r.response.status)}`, "error");
    await this.pollSequence();
  }

  /** The sequence's state; polled while it runs (and on every refresh). */
  async pollSequence(): Promise<void> {
    const r = await api.GET("/api/calibration/sequence");
    if (r.data) this.showSequence(r.data);
    else if (r.error) this.seqStatus.textContent = `sequence: ${errorText(r.error)}`;
  }

  private scheduleSequencePoll(): void {
    window.clearTimeout(this.sequenceTimer);
    this.sequenceTimer = window.setTimeout(() => void this.pollSequence(), SEQUENCE_POLL_MS);
  }

  private showSequence(job: SequenceJob): void {
    const running = job.status === "running";
    const wasRunning = this.seqStatus.dataset.status === "running";
    this.seqStart.disabled = running;
    this.seqAbort.disabled = !running;
    this.seqProgress.value = Number.isFinite(job.progress) ? job.progress : 0;
    this.seqStatus.dataset.status = job.status;
    this.seqStatus.textContent = running
      ? `${job.rig}: ${job.stage || "starting"} (step ${job.step} of ${job.steps}, ${fmt(100 * job.progress, 0, "%")})`
      : job.status === "idle"
        ? "idle"
        : job.status === "completed"
          ? `completed: profile ${job.profile_id ?? "—"}${job.applied ? ", in force" : ""} from runs ${job.run_ids.join(", ") || "—"}`
          : job.status === "failed"
            ? `failed at ${job.stage || "start"}: ${job.error ?? "no reason given"}`
            : `aborted at ${job.stage || "start"} (step ${job.step} of ${job.steps})`;
    if (running) this.scheduleSequencePoll();
    const result = asFit(job.result);
    if (job.status === "completed" && result && this.seqResult.dataset.profile !== (job.profile_id ?? "")) {
      this.seqResult.dataset.profile = job.profile_id ?? "";
      const profileId = job.profile_id; // a const: its narrowing holds in the button's closure
      this.seqResult.replaceChildren(
        h("h2", {}, `Result${job.profile_id ? `: profile ${job.profile_id}` : ""}`),
        paramTable(result, this.inForce?.model ?? null, "cal-seq-params"),
        ...(profileId
          ? [h("button", { id: "cal-seq-open", onclick: () => void this.open(profileId) }, "Open the profile")]
          : []),
      );
    }
    if (wasRunning && !running) void this.refresh(); // the new profile, and the model in force if applied
  }
}

/** Why a leased write was refused when the panel holds no lease. */
function leaseHint(status: number): string {
  return status === 403 && !currentLeaseId() ? " (take control first: the lease)" : "";
}
