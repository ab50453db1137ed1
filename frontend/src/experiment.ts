// Experiment launcher: the paper's step, sine, load and torque-step experiments with their
// parameters and defaults; progress and abort.
import { type Answer, api, chosen, type ControllerName, errorText, type PlanIn, type PlanKind, type Schemas } from "./api/client";
import { fmt, h, toast } from "./dom";

interface Field {
  key: string;
  label: string;
  unit: string;
  value: number | string;
}

/** What the form holds: numbers by key, and step lists as "time_s:value" pairs. */
interface Values {
  num(key: string): number;
  steps(key: string): [number, number][];
}

const ANGLE_STEPS: Field = { key: "steps", label: "steps", unit: "t (s) : angle (rad)", value: "0.5:0.4, 3.0:-0.4, 5.5:0.0" };
const EIGHT_S: Field = { key: "duration_s", label: "duration", unit: "s", value: 8 };

/** The plans' defaults (app/experiments/plans.py) and how the form's values make the plan the
 * server takes (typed: a field the plan does not have fails to compile). */
const PLANS: Partial<Record<PlanKind, { title: string; fields: Field[]; plan: (v: Values) => PlanIn }>> = {
  step: {
    title: "Steps (paper's a)",
    fields: [ANGLE_STEPS, EIGHT_S],
    plan: (v) => ({ kind: "step", steps: v.steps("steps"), duration_s: v.num("duration_s") }),
  },
  sine: {
    title: "Sine (paper's b)",
    fields: [
      { key: "amplitude_rad", label: "amplitude", unit: "rad", value: 0.15 },
      { key: "omega_rad_s", label: "ω", unit: "rad/s", value: 2.0 },
      { key: "offset_rad", label: "offset", unit: "rad", value: 0.0 },
      { key: "duration_s", label: "duration", unit: "s", value: 10 },
    ],
    plan: (v) => ({ kind: "sine", amplitude_rad: v.num("amplitude_rad"), omega_rad_s: v.num("omega_rad_s"),
      offset_rad: v.num("offset_rad"), duration_s: v.num("duration_s") }),
  },
  load: {
    title: "Steps with the 0.8 kg load (paper's c)",
    fields: [
      ANGLE_STEPS,
      { key: "mass_kg", label: "load", unit: "kg", value: 0.8 },
      { key: "attach_at_s", label: "attach at", unit: "s", value: 0.0 },
      EIGHT_S,
    ],
    plan: (v) => ({ kind: "load", steps: v.steps("steps"), mass_kg: v.num("mass_kg"), attach_at_s: v.num("attach_at_s"),
      duration_s: v.num("duration_s") }),
  },
  relay: {
    title: "Relay auto-tuning (K_crit, T_crit → ZN gains)",
    fields: [
      { key: "angle_rad", label: "about", unit: "rad", value: 0.0 },
      { key: "relay_dp_kgcm2", label: "relay d", unit: "kg/cm² (≤ 1)", value: 0.5 },
      { key: "hysteresis_rad", label: "hysteresis", unit: "rad", value: 0.002 },
      { key: "settle_s", label: "settle", unit: "s", value: 2 },
      { key: "duration_s", label: "duration", unit: "s", value: 6 },
    ],
    plan: (v) => ({ kind: "relay", angle_rad: v.num("angle_rad"), relay_dp_kgcm2: v.num("relay_dp_kgcm2"),
      hysteresis_rad: v.num("hysteresis_rad"), settle_s: v.num("settle_s"), duration_s: v.num("duration_s") }),
  },
  "torque-step": {
    title: "Torque steps (joint clamped)",
    fields: [
      { key: "steps", label: "steps", unit: "t (s) : torque (N·m)", value: "0.2:1.0, 1.2:2.0, 2.2:-1.0" },
      { key: "clamp_angle_rad", label: "clamp at", unit: "rad", value: 0.0 },
      { key: "duration_s", label: "duration", unit: "s", value: 3 },
    ],
    plan: (v) => ({ kind: "torque-step", steps: v.steps("steps"), clamp_angle_rad: v.num("clamp_angle_rad"),
      duration_s: v.num("duration_s") }),
  },
};
const KINDS = Object.keys(PLANS).filter((k): k is PlanKind => k in PLANS);
const CONTROLLERS: ControllerName[] = ["pi-mbpi", "pi-mbpi-adaptive", "pi-pi", "pid-zn", "pid-chr", "pid", "pi-mbpi-paper", "pi-pi-paper", "torque"];

export class ExperimentPanel {
  private kind: PlanKind = "step";
  private readonly kindSelect = h("select", { id: "exp-kind", "aria-label": "experiment" });
  private readonly controller = h("select", { id: "exp-controller", "aria-label": "controller" });
  private readonly fields = h("div", { class: "gains", id: "exp-fields" });
  private readonly progress = h("progress", { id: "exp-progress", max: 1, value: 0 });
  private readonly status = h("span", { id: "exp-status", class: "muted" }, "idle");
  private readonly abortBtn = h("button", { id: "exp-abort", disabled: true, onclick: () => void this.abort() }, "Abort");
  private runId: string | null = null;
  private readonly relayBox = h("div", { id: "relay-result", class: "relay", hidden: true });
  onFinished: () => void = () => {};
  /** Stage proposed gains in the controller editor (wired by main). */
  onStageGains: (mode: ControllerName, gains: Record<string, number>) => void = () => {};

  constructor(root: HTMLElement) {
    for (const k of KINDS) this.kindSelect.append(h("option", { value: k }, PLANS[k]?.title ?? k));
    this.kindSelect.addEventListener("change", () => {
      this.kind = chosen(this.kindSelect, KINDS);
      this.renderFields();
    });
    for (const c of CONTROLLERS) this.controller.append(h("option", { value: c }, c));
    root.append(
      h("h2", {}, "Experiment"),
      h("div", { class: "row" }, this.kindSelect, h("label", {}, "with ", this.controller)),
      this.fields,
      h("div", { class: "row" }, h("button", { id: "exp-start", class: "primary", onclick: () => void this.start() }, "Start"),
        this.abortBtn, this.progress, this.status),
      this.relayBox,
    );
    this.renderFields();
  }

  private renderFields(): void {
    this.fields.replaceChildren(...PLANS[this.kind]!.fields.map((f) =>
      h("label", { class: "gain" }, h("span", { class: "key" }, f.label),
        h("input", { type: typeof f.value === "number" ? "number" : "text", step: "any", value: String(f.value), "data-field": f.key }),
        h("span", { class: "unit" }, f.unit))));
    if (this.kind === "torque-step") this.controller.value = "torque";
    else if (this.controller.value === "torque") this.controller.value = "pi-mbpi";
  }

  private plan(): PlanIn {
    const text = (key: string) => this.fields.querySelector<HTMLInputElement>(`input[data-field="${key}"]`)?.value ?? "";
    const values: Values = {
      num: (key) => Number(text(key)),
      // A pair the server refuses (one number, a word) stays a pair of NaN: the 422 names the step.
      steps: (key) => text(key).split(",").map((pair) => {
        const [t = NaN, v = NaN] = pair.split(":").map((x) => Number(x.trim()));
        return [t, v];
      }),
    };
    return PLANS[this.kind]!.plan(values);
  }

  private async start(): Promise<void> {
    const body = { plan: this.plan(), controller: chosen(this.controller, CONTROLLERS) };
    const r = await api.POST("/api/experiments", { body });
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

  /** Called on run events and by a slow poll: progress bar and status. */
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
      : cur.run_id ? `${cur.run_id}: ${cur.status}` : "idle";
    this.status.dataset.status = cur.status;
    if (wasActive && !cur.active) {
      this.onFinished();
      if (cur.plan?.kind === "relay" && cur.status === "completed" && cur.run_id) void this.showRelay(cur.run_id, cur.controller ?? "pid");
    }
  }

  /** The relay run's estimate once the recorder has written it: K_crit, T_crit and the ZN gains. */
  private async showRelay(runId: string, controller: string): Promise<void> {
    for (let i = 0; i < 40; i++) {
      const r = await api.GET("/api/runs/{run_id}", { params: { path: { run_id: runId } } });
      const m = r.data?.metrics;
      if (r.data?.status === "completed" && m) {
        if (!m.K_crit || !m.zn_pid) {
          this.relayBox.replaceChildren(h("span", {}, "relay: no steady limit cycle (raise d or the duration)"));
        } else {
          const pid = m.zn_pid;
          this.relayBox.replaceChildren(
            h("span", { id: "relay-kcrit" }, `K_crit ${fmt(m.K_crit, 2, "(kg/cm²)/rad")}, T_crit ${fmt(m.T_crit_s, 3, "s")} from ${m.relay_cycles} cycles → ZN PID: Kp ${fmt(pid.Kp, 3)}, Ki ${fmt(pid.Ki, 2)}, Kd ${fmt(pid.Kd, 4)}`),
            h("button", { id: "relay-stage", title: `proposed for ${controller}'s loop; Apply in the editor sends them`, onclick: () => this.onStageGains("pid", pid) }, "Stage in the pid editor"),
          );
        }
        this.relayBox.hidden = false;
        return;
      }
      await new Promise((res) => setTimeout(res, 500));
    }
  }
}
