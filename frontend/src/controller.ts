// Controller switcher and gain editor. Edits are staged; while one types, the predicted
// closed-loop poles and the Hurwitz verdict come from POST /api/analysis (a small pole plot);
// Apply sends them (unstable gains need an explicit confirmation), Revert drops them.
import { api, chosen, type ControllerName, errorText, must, type Schemas } from "./api/client";
import { jointQuery } from "./joint";
import { coalesce, fmt, h, toast } from "./dom";

type Controller = Schemas["ControllerPublic"];
type GainValue = Schemas["GainsUpdate"]["gains"][string];

type Offer = Schemas["PresetPublic"]["offered"][number];

/** The presets the server offers for `use`, in its order (a fact of app/control/gains.py). */
export function offeredFor(presets: readonly Schemas["PresetPublic"][], use: Offer): ControllerName[] {
  return presets.filter((p) => p.offered.includes(use)).map((p) => p.name);
}

export class ControllerPanel {
  private state: Controller | null = null;
  private editing: ControllerName = "pi-mbpi";
  private staged: Record<string, GainValue> = {};
  private analysisTimer: number | undefined;
  private analysisSeq = 0;
  /** The verdict on the staged gains (null while an analysis is on its way). */
  private stagedStable: boolean | null = null;
  private readonly modes = h("div", { class: "modes", role: "group", "aria-label": "controller" });
  private readonly applied = h("div", { class: "applied", id: "mode-applied" });
  private readonly editorTitle = h("span", { class: "muted", id: "gains-title" });
  private readonly form = h("div", { class: "gains", id: "gain-form" });
  private readonly verdict = h("div", { class: "verdict", id: "verdict" });
  private readonly estimate = h("div", {
    class: "estimate muted",
    id: "adapt-estimate",
    "aria-live": "polite",
    hidden: true,
  });
  private readonly poles = document.createElementNS("http://www.w3.org/2000/svg", "svg");
  private readonly presetSelect = h("select", {
    id: "preset-select",
    "aria-label": "preset",
    onchange: () => this.loadPreset(),
  });
  private readonly editSelect = h("select", {
    id: "edit-select",
    "aria-label": "gains of",
    onchange: () => this.edit(chosen(this.editSelect, this.names())),
  });

  constructor(root: HTMLElement) {
    this.poles.setAttribute("viewBox", "0 0 200 120");
    this.poles.setAttribute("class", "poles");
    this.poles.setAttribute("role", "img");
    this.poles.setAttribute("aria-label", "closed-loop poles");
    root.append(
      h("h2", {}, "Controller"),
      this.modes,
      this.applied,
      h("div", { class: "row" }, h("label", {}, "edit gains of ", this.editSelect), this.editorTitle),
      this.form,
      h(
        "div",
        { class: "row" },
        h("button", { id: "gains-apply", class: "primary", onclick: () => void this.apply() }, "Apply"),
        h("button", { id: "gains-revert", onclick: () => this.revert() }, "Revert"),
        h("label", {}, "preset ", this.presetSelect),
        h(
          "button",
          { id: "preset-load", title: "stage the preset's gains (Apply sends them)", onclick: () => this.loadPreset() },
          "Load",
        ),
      ),
      h("div", { class: "analysis" }, this.poles, this.verdict),
      this.estimate,
    );
  }

  /** The adaptive law's estimate against the model in force (hidden under any other law). */
  showEstimate(e: Schemas["EstimatePublic"] | null | undefined): void {
    this.estimate.hidden = !e;
    if (!e) return;
    this.estimate.dataset.ratio = String(e.A_ratio);
    this.estimate.textContent = `estimate: A r² ${fmt(e.A_r2_nm_per_rad, 2, "N·m/rad")} (model ${fmt(e.model_A_r2_nm_per_rad, 2)}, ×${fmt(e.A_ratio, 3)}) · friction ${fmt(e.friction_nm, 3, "N·m")} · ${e.updates.toLocaleString("en")} updates`;
  }

  get mode(): ControllerName {
    return this.state?.mode ?? "off";
  }

  /** A gain's unit, as the server's preset states it. */
  private unitOf(key: string): string {
    return this.state?.presets.find((p) => p.name === this.editing)?.units[key] ?? "";
  }

  /** Every controller the server has. */
  private names(): ControllerName[] {
    return this.state?.presets.map((p) => p.name) ?? [];
  }

  /** The server's presets, each time they are read (the launcher and the studies offer theirs). */
  onPresets: (presets: readonly Schemas["PresetPublic"][]) => void = () => {};

  /** One at a time (`coalesce`): each server event asks for one. */
  readonly refresh = coalesce(() => this.refreshNow());

  private async refreshNow(): Promise<void> {
    this.state = must(await api.GET("/api/controller", { params: jointQuery() }));
    this.onPresets(this.state.presets);
    if (!Object.keys(this.staged).length && this.mode !== "off" && this.mode in this.state.all_gains)
      this.editing = this.mode;
    this.render(true);
  }

  /** Everything from the state; `keepTyped`: a field with the cursor in it keeps what is typed. */
  private render(keepTyped = false): void {
    const s = this.state;
    if (!s) return;
    this.modes.replaceChildren(
      ...offeredFor(s.presets, "switch").map((m) =>
        h(
          "button",
          {
            class: m === s.mode ? "mode active" : "mode",
            "data-mode": m,
            "aria-pressed": String(m === s.mode),
            title: s.presets.find((p) => p.name === m)?.description ?? m,
            onclick: () => void this.switchTo(m),
          },
          m,
        ),
      ),
    );
    this.editSelect.replaceChildren(
      ...this.names()
        .filter((m) => Object.keys(s.all_gains[m] ?? {}).length)
        .map((m) => h("option", { value: m, selected: m === this.editing }, m)),
    );
    this.presetSelect.replaceChildren(
      ...s.presets
        .filter((p) => p.law === s.presets.find((q) => q.name === this.editing)?.law)
        .map((p) => h("option", { value: p.name, selected: p.name === this.editing }, p.name)),
    );
    this.renderForm(keepTyped);
  }

  private current(): Record<string, GainValue> {
    return this.state?.all_gains[this.editing] ?? {};
  }

  /** The controller and keys the form's inputs were built for ("" before the first render). */
  private formShape = "";

  /** The form, updated in place when it already shows this controller's keys: a refresh that lands
   * while one types (the gains event after an Apply, another operator's change) never replaces the
   * input under the cursor, so no keystroke is lost; a field being edited keeps what was typed. */
  private renderForm(keepTyped = false): void {
    const gains = this.current();
    this.editorTitle.textContent = Object.keys(this.staged).length ? "edited, not applied" : "as applied";
    const shape = JSON.stringify([this.editing, Object.entries(gains).map(([k, v]) => [k, typeof v])]);
    if (shape === this.formShape) {
      for (const input of this.form.querySelectorAll<HTMLInputElement>("input[data-gain]")) {
        const key = input.dataset.gain ?? "";
        input.classList.toggle("staged", key in this.staged);
        if (keepTyped && input === document.activeElement) continue; // what is being typed stays
        input.value = String(this.staged[key] ?? gains[key]);
      }
      return;
    }
    this.formShape = shape;
    const rows = Object.entries(gains).map(([key, value]) => {
      const v = this.staged[key] ?? value;
      const input =
        typeof value === "number"
          ? h("input", {
              type: "number",
              step: "any",
              value: String(v),
              name: key,
              "data-gain": key,
              class: key in this.staged ? "staged" : "",
              oninput: (ev: Event) => this.stage(key, (ev.target as HTMLInputElement).value),
            })
          : h("input", {
              type: "text",
              value: String(v),
              name: key,
              "data-gain": key,
              oninput: (ev: Event) => this.stage(key, (ev.target as HTMLInputElement).value, false),
            });
      return h(
        "label",
        { class: "gain" },
        h("span", { class: "key" }, key),
        input,
        h("span", { class: "unit" }, this.unitOf(key)),
      );
    });
    this.form.replaceChildren(...rows);
    if (!rows.length) this.form.append(h("p", { class: "muted" }, "off: no gains"));
  }

  private stage(key: string, raw: string, numeric = true): void {
    const base = this.current()[key];
    const value: GainValue = numeric ? Number(raw) : raw;
    if (raw === "" || (typeof value === "number" && !Number.isFinite(value))) {
      this.verdict.textContent = `${key}: a number is needed`;
      this.verdict.dataset.kind = "bad";
      return;
    }
    if (value === base) delete this.staged[key];
    else this.staged[key] = value;
    this.editorTitle.textContent = Object.keys(this.staged).length ? "edited, not applied" : "as applied";
    window.clearTimeout(this.analysisTimer);
    this.analysisTimer = window.setTimeout(() => void this.analyse(), 150);
  }

  /** Edit another controller's gains (the switcher's buttons switch; this only edits). */
  edit(mode: ControllerName): void {
    this.editing = mode;
    this.staged = {};
    this.render();
    void this.analyse();
  }

  /** Stage gains proposed elsewhere (the relay experiment's ZN gains) for a controller; Apply sends them. */
  stageGains(mode: ControllerName, gains: Record<string, number>): void {
    this.edit(mode);
    const cur = this.current();
    for (const [k, v] of Object.entries(gains)) if (k in cur && v !== cur[k]) this.staged[k] = v;
    this.renderForm();
    void this.analyse();
  }

  revert(): void {
    this.staged = {};
    this.renderForm();
    void this.analyse();
  }

  private loadPreset(): void {
    const preset = this.state?.presets.find((p) => p.name === this.presetSelect.value);
    if (!preset) return;
    const cur = this.current();
    this.staged = {};
    for (const [k, v] of Object.entries(preset.defaults)) if (k in cur && v !== cur[k]) this.staged[k] = v;
    this.renderForm();
    void this.analyse();
  }

  private full(): Record<string, GainValue> {
    return { ...this.current(), ...this.staged };
  }

  async analyse(): Promise<void> {
    if (this.editing === "off") return;
    const seq = ++this.analysisSeq;
    this.stagedStable = null;
    const r = await api.POST("/api/analysis", {
      params: jointQuery(),
      body: { mode: this.editing, gains: this.full() },
    });
    if (seq !== this.analysisSeq) return; // a newer edit is on its way
    if (r.error || !r.data) {
      this.verdict.textContent = `analysis: ${JSON.stringify(r.error)}`;
      this.verdict.dataset.kind = "bad";
      return;
    }
    const a = r.data;
    const poles = a.poles;
    this.drawPoles(poles);
    const stable = a.stable !== false;
    this.stagedStable = stable;
    this.verdict.dataset.kind = stable ? "good" : "bad";
    this.verdict.textContent = poles.length
      ? `${stable ? "stable" : "UNSTABLE"} ${a.hurwitz_minors?.length ? `by Hurwitz (${a.hurwitz_minors.length} minors)` : "by the closed-loop poles"}; least damping ζ = ${fmt(a.damping_min, 3)}; ${poles.length} poles${rangeText(a.estimate_range)}`
      : "no linear model for this controller";
  }

  private drawPoles(poles: number[][]): void {
    const svg = this.poles;
    const ns = "http://www.w3.org/2000/svg";
    const maxRe = Math.max(1, ...poles.map(([re = 0]) => Math.abs(re)));
    const maxIm = Math.max(1, ...poles.map(([, im = 0]) => Math.abs(im)));
    // The imaginary axis at x = 180: the left half-plane gets 170 px, the right 18 px.
    const x = (re: number) => 180 + (re / maxRe) * (re < 0 ? 170 : 18);
    const y = (im: number) => 60 - (im / maxIm) * 50;
    const line = (x1: number, y1: number, x2: number, y2: number, cls: string) => {
      const l = document.createElementNS(ns, "line");
      l.setAttribute("x1", String(x1));
      l.setAttribute("y1", String(y1));
      l.setAttribute("x2", String(x2));
      l.setAttribute("y2", String(y2));
      l.setAttribute("class", cls);
      return l;
    };
    const label = (tx: number, ty: number, text: string) => {
      const t = document.createElementNS(ns, "text");
      t.setAttribute("x", String(tx));
      t.setAttribute("y", String(ty));
      t.setAttribute("class", "axis-label");
      t.textContent = text;
      return t;
    };
    svg.replaceChildren(
      line(0, 60, 200, 60, "axis"),
      line(180, 0, 180, 120, "axis"),
      label(2, 58, `Re −${maxRe.toFixed(0)} s⁻¹`),
      label(140, 10, `Im ±${maxIm.toFixed(0)} s⁻¹`),
      ...poles.map(([re = 0, im = 0]) => {
        const g = document.createElementNS(ns, "text");
        g.setAttribute("x", String(x(re) - 3));
        g.setAttribute("y", String(y(im) + 3));
        g.setAttribute("class", re < 0 ? "pole" : "pole unstable");
        g.textContent = "×";
        return g;
      }),
    );
  }

  private async switchTo(mode: ControllerName): Promise<void> {
    const r = await api.PUT("/api/controller/mode", { params: jointQuery(), body: { mode } });
    if (r.error || !r.data) {
      toast(`switch to ${mode}: ${errorText(r.error)}`, "error");
      return;
    }
    this.applied.textContent = `${mode} applied at t = ${fmt(r.data.applied_t_s, 3, "s")} (bumpless)`;
    this.staged = {};
    this.editing = mode === "off" ? this.editing : mode;
    await this.refresh();
    void this.analyse();
  }

  private async apply(force = false): Promise<void> {
    if (!force && this.stagedStable === false) {
      // The analysis already said so: ask before sending rather than be refused.
      if (window.confirm(`${this.verdict.textContent}.\nApply these unstable gains anyway?`)) await this.apply(true);
      else toast("unstable gains not applied", "error");
      return;
    }
    const r = await api.PUT("/api/controller/gains", {
      params: jointQuery(),
      body: { mode: this.editing, gains: this.staged, force },
    });
    if (r.response.status === 409 && !force) {
      const detail = r.error?.detail;
      if (typeof detail === "object" && window.confirm(`${detail.message}.\nApply these unstable gains anyway?`)) {
        await this.apply(true);
      }
      return;
    }
    if (r.error || !r.data) {
      toast(`gains: ${errorText(r.error)}`, "error");
      return;
    }
    toast(`gains of ${this.editing} applied at t = ${fmt(r.data.applied_t_s, 3, "s")}${force ? " (forced)" : ""}`);
    this.staged = {};
    await this.refresh();
  }
}

/** The adaptive law's verdict also covers its estimate's range: say so, and where it fails. */
function rangeText(r: Schemas["EstimateRange"] | null | undefined): string {
  if (!r) return "";
  const xs = r.points.map((p) => p.A_ratio);
  const bad = r.points.filter((p) => !p.stable).map((p) => `×${fmt(p.A_ratio, 2)}`);
  return `; sampled loop judged with the A r² estimate across ×${fmt(Math.min(...xs), 2)}–${fmt(Math.max(...xs), 2)}${bad.length ? ` (unstable at ${bad.join(", ")})` : ""}`;
}
