// Studies: start a sweep on the server (POST /api/sweeps, off the live loop), follow it, and
// look at a finished one: a heat map of a metric over its two axes with the cells the
// analysis calls unstable crossed out (hover for the numbers), or a line over one axis.
import uPlot from "uplot";
import { api, chosen, type ControllerName, errorText, must, type PlanKind, type Schemas } from "./api/client";
import { fieldFacts, loadFacts } from "./api/facts";
import { offeredFor } from "./controller";
import { coalesce, fmt, h, toast } from "./dom";

type Row = Record<string, number | boolean | string | null>;
type Axis = Schemas["SweepAxisPublic"];

const KINDS: PlanKind[] = ["sine", "step", "load"];

/** viridis, sampled: low values dark blue, high values yellow. */
const VIRIDIS = [
  "#440154",
  "#482878",
  "#3e4989",
  "#31688e",
  "#26828e",
  "#1f9e89",
  "#35b779",
  "#6ece58",
  "#b5de2b",
  "#fde725",
];

/** A summary column's unit: a run metric's, as the server's schema states it. */
const metricUnit = (name: string): string => fieldFacts("RunMetrics", name).unit;

export class StudiesPanel {
  private readonly controller = h("select", { id: "st-controller", "aria-label": "controller" });
  private readonly plan = h("select", { id: "st-plan", "aria-label": "plan" });
  private readonly xKey = h("select", { id: "st-x", "aria-label": "x axis" });
  private readonly yKey = h("select", { id: "st-y", "aria-label": "y axis" });
  private readonly xRange = h("input", { id: "st-x-range", "aria-label": "x range START:STOP:N" });
  private readonly yRange = h("input", { id: "st-y-range", "aria-label": "y range START:STOP:N" });
  private readonly duration = h("input", {
    id: "st-duration",
    type: "number",
    value: "5",
    step: "any",
    "aria-label": "run length (s)",
  });
  private readonly list = h("table", { class: "runs", id: "sweeps-table" });
  private readonly metric = h("select", { id: "st-metric", "aria-label": "metric" });
  private readonly view = h("div", { class: "sweep-view", id: "sweep-view" });
  private readonly canvas = h("canvas", { id: "sweep-map", width: 640, height: 360 });
  private readonly hover = h("div", { class: "muted", id: "sweep-hover" });
  private rows: Row[] = [];
  private axes: string[] = [];
  private controllers: ControllerName[] = [];
  private suggested: Axis[] = [];
  private current: string | null = null;
  private line: uPlot | null = null;

  constructor(root: HTMLElement) {
    for (const p of KINDS) this.plan.append(h("option", { value: p }, p));
    this.controller.addEventListener("change", () => void this.fillKeys());
    this.xKey.addEventListener("change", () => (this.xRange.value = this.defaultRange(this.xKey.value)));
    this.yKey.addEventListener("change", () => (this.yRange.value = this.defaultRange(this.yKey.value)));
    this.metric.addEventListener("change", () => this.draw());
    this.canvas.addEventListener("mousemove", (ev) => this.onHover(ev));
    void loadFacts();
    root.append(
      h("h2", {}, "Studies: sweeps and robustness maps"),
      h(
        "div",
        { class: "row" },
        h("label", {}, "controller ", this.controller),
        h("label", {}, "plan ", this.plan),
        h("label", {}, "run length ", this.duration, " s"),
      ),
      h(
        "div",
        { class: "row" },
        h("label", {}, "x ", this.xKey),
        this.xRange,
        h("label", {}, "y ", this.yKey),
        this.yRange,
        h("button", { id: "st-start", class: "primary", onclick: () => void this.start() }, "Start sweep"),
      ),
      h(
        "p",
        { class: "muted" },
        "Ranges as START:STOP:N, with the controller's current gains. Plant parameters change the simulated joint, not the controller's model. Runs on the server's CPUs, never the loop's.",
      ),
      h("div", { class: "table-wrap short" }, this.list),
      h("div", { class: "row" }, h("label", {}, "metric ", this.metric), this.hover),
      this.view,
    );
  }

  /** The controllers the server offers for sweeps (its presets, as /api/controller lists them). */
  setPresets(presets: readonly Schemas["PresetPublic"][]): void {
    const names = offeredFor(presets, "sweep");
    if (names.join() === this.controllers.join()) return;
    const keep = this.controller.value || "pi-mbpi";
    this.controllers = names;
    this.controller.replaceChildren(...names.map((c) => h("option", { value: c, selected: c === keep }, c)));
    void this.fillKeys();
  }

  /** The axes the server suggests for this controller (the plant's parameters, its gains), with their ranges. */
  private async fillKeys(): Promise<void> {
    if (!this.controllers.length) return;
    const controller = chosen(this.controller, this.controllers);
    const r = await api.GET("/api/sweeps/axes", { params: { query: { controller } } });
    if (r.error || !r.data) return toast(`sweep axes: ${errorText(r.error)}`, "error");
    if (this.controller.value !== controller) return; // changed meanwhile: that answer fills them
    this.suggested = r.data;
    const option = (a: Axis, pick: string) =>
      h(
        "option",
        { value: a.key, selected: a.key === pick, title: `${a.label} (${a.unit || "no unit"})` },
        a.unit ? `${a.key} (${a.unit})` : a.key,
      );
    const plant = this.suggested.filter((a) => a.kind === "plant");
    const [x = "", y = ""] = plant.map((a) => a.key);
    this.xKey.replaceChildren(...this.suggested.map((a) => option(a, x)));
    this.yKey.replaceChildren(h("option", { value: "" }, "(none)"), ...this.suggested.map((a) => option(a, y)));
    this.xRange.value = this.defaultRange(this.xKey.value);
    this.yRange.value = this.defaultRange(this.yKey.value);
  }

  private defaultRange(key: string): string {
    const a = this.suggested.find((s) => s.key === key);
    return a ? `${a.start}:${a.stop}:${a.n}` : "";
  }

  private async start(): Promise<void> {
    const grid = [`${this.xKey.value}=${this.xRange.value}`];
    if (this.yKey.value) grid.unshift(`${this.yKey.value}=${this.yRange.value}`);
    // For the gains the controller runs with now (retuned ones included); a swept gain overrides its own.
    const current = must(await api.GET("/api/controller")).all_gains[this.controller.value] ?? {};
    const gains = Object.fromEntries(
      Object.entries(current).filter((e): e is [string, number] => typeof e[1] === "number"),
    );
    const body: Schemas["SweepCreate"] = {
      controller: chosen(this.controller, this.controllers),
      plan: { kind: chosen(this.plan, KINDS), duration_s: Number(this.duration.value) },
      gains,
      grid,
      analysis: true,
      executor: "local",
      seed: 0,
    };
    const r = await api.POST("/api/sweeps", { body });
    if (r.error || !r.data) return toast(`sweep: ${errorText(r.error)}`, "error");
    toast(`sweep ${r.data.sweep_id}: ${r.data.points} points started`);
    this.current = r.data.sweep_id;
    await this.refresh();
  }

  /** One at a time (`coalesce`): each server event asks for one. */
  readonly refresh = coalesce(() => this.refreshNow());

  private async refreshNow(): Promise<void> {
    const sweeps = must(await api.GET("/api/sweeps"));
    this.list.replaceChildren(
      h("thead", {}, h("tr", {}, ...["sweep", "status", "points", "wall (s)", ""].map((c) => h("th", {}, c)))),
      h(
        "tbody",
        {},
        ...sweeps.map((s) =>
          h(
            "tr",
            { "data-sweep": s.sweep_id, "data-status": s.status },
            h("td", {}, s.sweep_id),
            h("td", {}, s.status),
            h("td", {}, String(s.points ?? "—")),
            h("td", {}, fmt(s.wall_s, 1)),
            h(
              "td",
              {},
              s.status === "completed" ? h("button", { onclick: () => void this.open(s.sweep_id) }, "Show") : s.detail,
            ),
          ),
        ),
      ),
    );
    const mine = sweeps.find((s) => s.sweep_id === this.current);
    if (mine?.status === "running") window.setTimeout(() => void this.refresh(), 1000);
    else if (mine?.status === "completed" && this.view.dataset.sweep !== mine.sweep_id) await this.open(mine.sweep_id);
    else if (mine?.status === "failed") toast(`sweep ${mine.sweep_id} failed: ${mine.detail}`, "error");
  }

  async open(sweepId: string): Promise<void> {
    const r = await api.GET("/api/sweeps/{sweep_id}/summary", {
      params: { path: { sweep_id: sweepId }, query: { format: "json" } },
    });
    if (r.error || !r.data || !("rows" in r.data)) return toast(`sweep ${sweepId}: ${errorText(r.error)}`, "error");
    this.rows = r.data.rows;
    const info = must(await api.GET("/api/sweeps/{sweep_id}", { params: { path: { sweep_id: sweepId } } }));
    const grid = (info.spec?.spec.grid ?? []).map((g) => g.split("=")[0] ?? g);
    this.axes = grid;
    const skip = new Set(["index", "stable", ...grid]);
    const metrics = Object.keys(this.rows[0] ?? {}).filter(
      (k) => !skip.has(k) && this.rows.some((row) => typeof row[k] === "number"),
    );
    const keep = this.metric.value;
    this.metric.replaceChildren(
      ...metrics.map((m) => h("option", { value: m, selected: m === (keep || "max_abs_error_rad") }, m)),
    );
    this.view.dataset.sweep = sweepId;
    this.draw();
  }

  private values(key: string): number[] {
    return [...new Set(this.rows.map((r) => r[key] as number))].sort((a, b) => a - b);
  }

  draw(): void {
    const metric = this.metric.value;
    this.line?.destroy();
    this.line = null;
    const [first, second] = this.axes;
    if (first !== undefined && second !== undefined) {
      this.view.replaceChildren(this.canvas);
      this.drawMap(second, first, metric);
    } else if (first !== undefined) {
      const x = first;
      const rows = [...this.rows].sort((a, b) => (a[x] as number) - (b[x] as number));
      this.view.replaceChildren();
      this.line = new uPlot(
        {
          width: 640,
          height: 300,
          scales: { x: { time: false } },
          axes: [{ label: x }, { label: `${metric} (${metricUnit(metric)})` }],
          series: [{ label: x }, { label: metric, stroke: "#1f6feb", width: 2 }],
        },
        [rows.map((r) => r[x] as number), rows.map((r) => r[metric] as number | null)] as uPlot.AlignedData,
        this.view,
      );
    }
    this.view.dataset.metric = metric;
  }

  private drawMap(xKey: string, yKey: string, metric: string): void {
    const xs = this.values(xKey);
    const ys = this.values(yKey);
    const ctx = this.canvas.getContext("2d");
    if (!ctx) return; // no 2D canvas in this browser: nothing to draw on
    const W = this.canvas.width;
    const H = this.canvas.height;
    const pad = { l: 60, r: 120, t: 10, b: 40 };
    const cw = (W - pad.l - pad.r) / xs.length;
    const ch = (H - pad.t - pad.b) / ys.length;
    const vals = this.rows.map((r) => r[metric]).filter((v): v is number => typeof v === "number");
    const lo = Math.min(...vals);
    const hi = Math.max(...vals);
    ctx.clearRect(0, 0, W, H);
    ctx.font = "11px system-ui";
    for (const r of this.rows) {
      const i = xs.indexOf(r[xKey] as number);
      const j = ys.indexOf(r[yKey] as number);
      const v = r[metric];
      const x0 = pad.l + i * cw;
      const y0 = H - pad.b - (j + 1) * ch;
      ctx.fillStyle =
        typeof v === "number"
          ? (VIRIDIS[Math.min(9, Math.floor(((v - lo) / (hi - lo || 1)) * 9.999))] ?? "#ccc")
          : "#ccc";
      ctx.fillRect(x0, y0, cw + 0.5, ch + 0.5);
      if (r.stable === false) {
        ctx.strokeStyle = "#d1242f";
        ctx.lineWidth = 2;
        ctx.beginPath();
        ctx.moveTo(x0 + 3, y0 + 3);
        ctx.lineTo(x0 + cw - 3, y0 + ch - 3);
        ctx.moveTo(x0 + cw - 3, y0 + 3);
        ctx.lineTo(x0 + 3, y0 + ch - 3);
        ctx.stroke();
      }
    }
    // The analysis's boundary: a red edge between every stable and unstable pair of cells.
    const stableAt = new Map(
      this.rows.map((r) => [`${xs.indexOf(r[xKey] as number)},${ys.indexOf(r[yKey] as number)}`, r.stable]),
    );
    ctx.strokeStyle = "#ff2d2d";
    ctx.lineWidth = 3;
    let edges = 0;
    for (let i = 0; i < xs.length; i++) {
      for (let j = 0; j < ys.length; j++) {
        const here = stableAt.get(`${i},${j}`);
        const right = stableAt.get(`${i + 1},${j}`);
        const up = stableAt.get(`${i},${j + 1}`);
        const x1 = pad.l + (i + 1) * cw;
        const y1 = H - pad.b - (j + 1) * ch;
        if (typeof here === "boolean" && typeof right === "boolean" && here !== right) {
          ctx.beginPath();
          ctx.moveTo(x1, y1);
          ctx.lineTo(x1, y1 + ch);
          ctx.stroke();
          edges++;
        }
        if (typeof here === "boolean" && typeof up === "boolean" && here !== up) {
          ctx.beginPath();
          ctx.moveTo(x1 - cw, y1);
          ctx.lineTo(x1, y1);
          ctx.stroke();
          edges++;
        }
      }
    }
    this.canvas.dataset.boundaryEdges = String(edges);
    ctx.fillStyle = "#1f2328";
    ctx.fillText(`${xKey} →`, pad.l + (W - pad.l - pad.r) / 2 - 20, H - 8);
    ctx.fillText(fmt(xs[0], 3), pad.l, H - pad.b + 14);
    ctx.fillText(fmt(xs[xs.length - 1], 3), W - pad.r - 30, H - pad.b + 14);
    ctx.save();
    ctx.translate(14, H / 2 + 20);
    ctx.rotate(-Math.PI / 2);
    ctx.fillText(`${yKey} →`, 0, 0);
    ctx.restore();
    ctx.fillText(fmt(ys[0], 3), 20, H - pad.b - 2);
    ctx.fillText(fmt(ys[ys.length - 1], 3), 20, pad.t + 10);
    VIRIDIS.forEach((c, k) => {
      ctx.fillStyle = c;
      ctx.fillRect(
        W - pad.r + 20,
        H - pad.b - (k + 1) * ((H - pad.t - pad.b) / 10),
        16,
        (H - pad.t - pad.b) / 10 + 0.5,
      );
    });
    ctx.fillStyle = "#1f2328";
    const unit = metricUnit(metric);
    ctx.fillText(`${fmt(hi, 3)} ${unit}`, W - pad.r + 40, pad.t + 10);
    ctx.fillText(`${fmt(lo, 3)} ${unit}`, W - pad.r + 40, H - pad.b);
    ctx.fillText("✕ unstable", W - pad.r + 20, H - 20);
    ctx.fillStyle = "#ff2d2d";
    ctx.fillText("— boundary", W - pad.r + 20, H - 6);
    this.canvas.dataset.cells = String(this.rows.length);
    this.canvas.dataset.unstable = String(this.rows.filter((r) => r.stable === false).length);
    this.mapGeom = { xs, ys, pad, cw, ch, xKey, yKey };
  }

  private mapGeom: {
    xs: number[];
    ys: number[];
    pad: { l: number; b: number };
    cw: number;
    ch: number;
    xKey: string;
    yKey: string;
  } | null = null;

  private onHover(ev: MouseEvent): void {
    const g = this.mapGeom;
    if (!g) return;
    const rect = this.canvas.getBoundingClientRect();
    const px = ((ev.clientX - rect.left) / rect.width) * this.canvas.width;
    const py = ((ev.clientY - rect.top) / rect.height) * this.canvas.height;
    const i = Math.floor((px - g.pad.l) / g.cw);
    const j = Math.floor((this.canvas.height - g.pad.b - py) / g.ch);
    const row = this.rows.find((r) => r[g.xKey] === g.xs[i] && r[g.yKey] === g.ys[j]);
    const metric = this.metric.value;
    this.hover.textContent = row
      ? `${g.xKey} ${fmt(row[g.xKey] as number, 4)} · ${g.yKey} ${fmt(row[g.yKey] as number, 4)} · ${metric} ${fmt(row[metric] as number, 4, metricUnit(metric))} · ${row.stable === false ? "unstable" : "stable"} (ζ ${fmt(row.damping_min as number, 3)})`
      : "";
  }
}
