// Experiment launcher: the paper's step, sine, load and torque-step experiments with their
// parameters and defaults; progress and abort.
import {
  type Answer,
  api,
  chosen,
  type ControllerName,
  errorText,
  type PlanIn,
  type PlanKind,
  type Schemas,
} from "./api/client";
import { jointQuery } from "./joint";
import { fieldDefault, loadFacts, type PlanField, planFields } from "./api/facts";
import { offeredFor } from "./controller";
import { fmt, h, toast } from "./dom";

/** The plans the launcher offers and their titles; their fields, units and defaults are the
 * server's (its plan models, through the OpenAPI schema: app/experiments/plans.py). */
const PLANS: Partial<Record<PlanKind, string>> = {
  step: "Steps (paper's a)",
  sine: "Sine (paper's b)",
  load: "Steps with the 0.8 kg load (paper's c)",
  relay: "Relay auto-tuning (K_crit, T_crit → ZN gains)",
  "torque-step": "Torque steps (joint clamped)",
};
const KINDS = Object.keys(PLANS).filter((k): k is PlanKind => k in PLANS);

const isPairs = (v: unknown): v is [number, number][] => Array.isArray(v) && v.every((x) => Array.isArray(x));

/** A default as the form shows it: pairs as "t:v, t:v", lists as "a, b", numbers as they are. */
function shown(v: unknown): string {
  if (isPairs(v)) return v.map(([t, x]) => `${t}:${x}`).join(", ");
  if (Array.isArray(v)) return v.join(", ");
  // eslint-disable-next-line @typescript-eslint/no-base-to-string -- a scalar by now (a number, a string, a bool)
  return v === undefined || v === null ? "" : String(v);
}

/** The form's text as the field's type: pairs, a list, or a number. What does not parse stays NaN,
 * and the server's 422 names the field. */
function parsed(f: PlanField, text: string): unknown {
  const num = (x: string) => (x.trim() === "" ? NaN : Number(x.trim()));
  if (isPairs(f.default))
    return text.split(",").map((pair) => {
      const [t = "", v = ""] = pair.split(":");
      return [num(t), num(v)];
    });
  if (Array.isArray(f.default)) return text.split(",").map(num);
  return num(text);
}

export class ExperimentPanel {
  private kind: PlanKind = "step";
  private readonly kindSelect = h("select", { id: "exp-kind", "aria-label": "experiment" });
  private readonly controller = h("select", { id: "exp-controller", "aria-label": "controller" });
  private readonly fields = h("div", { class: "gains", id: "exp-fields" });
  private readonly progress = h("progress", { id: "exp-progress", max: 1, value: 0 });
  private readonly status = h("span", { id: "exp-status", class: "muted" }, "idle");
  private readonly abortBtn = h(
    "button",
    { id: "exp-abort", disabled: true, onclick: () => void this.abort() },
    "Abort",
  );
  private runId: string | null = null;
  private relayPending: { runId: string; controller: string } | null = null;
  private readonly savedRuns = new Set<string>();
  private readonly relayBox = h("div", { id: "relay-result", class: "relay", hidden: true });
  private readonly repeat = h("input", {
    id: "exp-repeat",
    type: "number",
    min: 1,
    max: 1000,
    step: 1,
    value: "1",
    "aria-label": "repeats when queued",
  });
  /** Queue the launcher's experiment (wired by main to the Queue tab). */
  onQueue: (item: Schemas["CampaignItem"], name: string) => void = () => {};
  /** Stage proposed gains in the controller editor (wired by main). */
  onStageGains: (mode: ControllerName, gains: Record<string, number>) => void = () => {};

  constructor(root: HTMLElement) {
    for (const k of KINDS) this.kindSelect.append(h("option", { value: k }, PLANS[k] ?? k));
    this.kindSelect.addEventListener("change", () => {
      this.kind = chosen(this.kindSelect, KINDS);
      this.renderFields();
    });
    root.append(
      h("h2", {}, "Experiment"),
      h("div", { class: "row" }, this.kindSelect, h("label", {}, "with ", this.controller)),
      this.fields,
      h(
        "div",
        { class: "row" },
        h("button", { id: "exp-start", class: "primary", onclick: () => void this.start() }, "Start"),
        h(
          "button",
          {
            id: "exp-queue",
            title: "add it to the queue (it runs when the loop and the lease are free)",
            onclick: () => this.queue(),
          },
          "Queue",
        ),
        h("label", {}, "×", this.repeat),
        this.abortBtn,
        this.progress,
        this.status,
      ),
      this.relayBox,
    );
    void loadFacts().then(() => this.renderFields());
  }

  private planFields: PlanField[] = [];
  private controllers: ControllerName[] = [];

  /** The controllers the server offers for experiments (its presets, as /api/controller lists them). */
  setPresets(presets: readonly Schemas["PresetPublic"][]): void {
    const names = offeredFor(presets, "experiment");
    if (names.join() === this.controllers.join()) return;
    const keep = this.controller.value;
    this.controllers = names;
    this.controller.replaceChildren(...names.map((c) => h("option", { value: c, selected: c === keep }, c)));
    void loadFacts().then(() => this.pickController(!keep)); // the preferred one is the schema's default
  }

  /** A torque plan runs the torque loop; any other plan a position controller (the server's
   * default one the first time, or when leaving a torque plan). */
  private pickController(first = false): void {
    const preferred = fieldDefault("ExperimentCreate", "controller");
    const position =
      this.controllers.find((c) => c === preferred) ?? this.controllers.find((c) => c !== "torque") ?? "";
    if (this.kind === "torque-step" && this.controllers.includes("torque")) this.controller.value = "torque";
    else if (first || this.controller.value === "torque" || !this.controller.value) this.controller.value = position;
  }

  private renderFields(): void {
    this.planFields = planFields(this.kind);
    this.fields.replaceChildren(
      ...this.planFields.map((f) =>
        h(
          "label",
          { class: "gain" },
          h("span", { class: "key" }, f.label),
          h("input", {
            type: typeof f.default === "number" ? "number" : "text",
            step: "any",
            value: shown(f.default),
            "data-field": f.key,
          }),
          h("span", { class: "unit" }, f.unit),
        ),
      ),
    );
    this.pickController();
  }

  private plan(): PlanIn {
    const text = (key: string) =>
      this.fields.querySelector<HTMLInputElement>(`input[data-field="${key}"]`)?.value ?? "";
    const plan: Record<string, unknown> = { kind: this.kind };
    for (const f of this.planFields) plan[f.key] = parsed(f, text(f.key));
    return plan as PlanIn;
  }

  private queue(): void {
    const repeat = Math.round(Number(this.repeat.value));
    if (!Number.isFinite(repeat) || repeat < 1 || repeat > 1000)
      return toast("repeats: a whole number from 1 to 1000", "error");
    this.onQueue(
      { plan: this.plan(), controller: chosen(this.controller, this.controllers), repeat },
      `panel ${this.kind}`,
    );
  }

  private async start(): Promise<void> {
    const body = { plan: this.plan(), controller: chosen(this.controller, this.controllers) };
    const r = await api.POST("/api/experiments", { params: jointQuery(), body });
    if (r.error || !r.data) {
      toast(`experiment: ${errorText(r.error)}`, "error");
      return;
    }
    this.runId = r.data.run_id ?? null;
    toast(`experiment ${this.runId} started`);
    this.update(r.data);
  }

  private async abort(): Promise<void> {
    if (!this.runId) return;
    const r = await api.POST("/api/experiments/{run_id}/abort", { params: { path: { run_id: this.runId } } });
    if (r.error) toast(`abort: ${errorText(r.error)}`, "error");
  }

  /** Called when the events socket opens and on run events: progress bar and status. */
  async poll(): Promise<void> {
    const r = await api.GET("/api/experiments/current");
    if (r.data) this.update(r.data);
  }

  private update(cur: Answer<Schemas["ExperimentPublic"]>): void {
    const wasActive = !this.abortBtn.disabled;
    this.progress.value = cur.progress;
    this.abortBtn.disabled = !cur.active;
    if (cur.run_id) this.runId = cur.run_id;
    this.status.textContent = cur.active
      ? `${cur.run_id}: ${fmt(cur.t_s, 1, "s")} of ${fmt(cur.duration_s, 1, "s")}`
      : cur.run_id
        ? `${cur.run_id}: ${cur.status}`
        : "idle";
    this.status.dataset.status = cur.status;
    if (wasActive && !cur.active && cur.plan?.kind === "relay" && cur.status === "completed" && cur.run_id) {
      this.relayPending = { runId: cur.run_id, controller: cur.controller ?? "pid" };
      if (this.savedRuns.has(cur.run_id)) this.saved(cur.run_id); // its file came first
    }
  }

  /** A run's file is written (the `run_saved` event): a relay run's estimate can be shown. */
  saved(runId: string): void {
    this.savedRuns.add(runId);
    const pending = this.relayPending;
    if (pending?.runId !== runId) return;
    this.relayPending = null;
    void this.showRelay(pending.runId, pending.controller);
  }

  /** The relay run's estimate from its catalogued metrics: K_crit, T_crit and the ZN gains. */
  private async showRelay(runId: string, controller: string): Promise<void> {
    const r = await api.GET("/api/runs/{run_id}", { params: { path: { run_id: runId } } });
    const m = r.data?.metrics;
    if (!m) return;
    const pid = m.zn_pid;
    if (!m.K_crit || !pid) {
      this.relayBox.replaceChildren(h("span", {}, "relay: no steady limit cycle (raise d or the duration)"));
    } else {
      this.relayBox.replaceChildren(
        h(
          "span",
          { id: "relay-kcrit" },
          `K_crit ${fmt(m.K_crit, 2, "(kg/cm²)/rad")}, T_crit ${fmt(m.T_crit_s, 3, "s")} from ${m.relay_cycles} cycles → ZN PID: Kp ${fmt(pid.Kp, 3)}, Ki ${fmt(pid.Ki, 2)}, Kd ${fmt(pid.Kd, 4)}`,
        ),
        h(
          "button",
          {
            id: "relay-stage",
            title: `proposed for ${controller}'s loop; Apply in the editor sends them`,
            onclick: () => this.onStageGains("pid", pid),
          },
          "Stage in the pid editor",
        ),
      );
    }
    this.relayBox.hidden = false;
  }
}
