// A calibration's fit drawn: for one of its runs, the measured angle and Δp against the model's
// (the server simulates the profile's model on the run's recorded Δp command), with the run's
// fit %; a chooser for the runs (fitting and held out), and the runs that can no longer be read.
import uPlot from "uplot";
import { type Answer, type Schemas } from "./api/client";
import { fmt, h } from "./dom";
import { DEG } from "./units";

type Fit = Answer<Schemas["CalibrationFit"]>;
type Curve = Fit["runs"][number];

const HEIGHT = 170;
const MEASURED = "#1f6feb";
const MODEL = "#d1242f";

const deg = (v: (number | null)[]) => v.map((x) => (x === null ? null : x * DEG));

/** The two charts of one run: angle (°) and Δp (kg/cm²), measured solid, model dashed. */
export class FitPlots {
  readonly el = h("div", { class: "cal-fitplot", id: "cal-fitplot" });
  private readonly chooser = h("div", { class: "row", role: "group", "aria-label": "run shown" });
  private readonly charts = h("div", { class: "cal-fitcharts" });
  private readonly notes = h("div", { class: "muted" });
  private plots: uPlot[] = [];
  private fit: Fit | null = null;

  constructor() {
    this.el.append(h("h3", {}, "Measured against model"), this.chooser, this.charts, this.notes);
    window.addEventListener("resize", () =>
      this.plots.forEach((p) => p.setSize({ width: this.width(), height: HEIGHT })),
    );
  }

  /** Show a profile's fit (its first run); a message instead when there is nothing to draw. */
  show(fit: Fit): void {
    this.fit = fit;
    this.el.dataset.profile = fit.profile_id;
    this.chooser.replaceChildren(
      ...fit.runs.map((c, i) =>
        h(
          "button",
          { "data-fit-run": c.run_id, "aria-pressed": "false", title: `run ${c.run_id}`, onclick: () => this.draw(i) },
          `${c.plan_kind} (${c.role === "fit" ? "fit" : "held out"}) · φ ${fmt(c.fit_pct.angle_rad, 1, "%")}`,
        ),
      ),
    );
    this.notes.replaceChildren(...fit.missing.map((m) => h("div", { class: "fit-missing" }, `not drawn: ${m}`)));
    if (fit.runs.length) this.draw(0);
    else this.message("none of this profile's runs can be read");
  }

  /** Nothing of the last profile: a message in place of the charts (loading, or why there is none). */
  clear(message: string): void {
    this.notes.replaceChildren(); // the runs another profile could not draw are not this one's
    this.message(message);
  }

  private message(text: string): void {
    this.destroy();
    this.charts.replaceChildren(h("p", { class: "muted", "data-fit-message": "" }, text));
  }

  private destroy(): void {
    this.plots.forEach((p) => p.destroy());
    this.plots = [];
    delete this.el.dataset.run;
    this.charts.replaceChildren();
  }

  private width(): number {
    return Math.max(360, this.el.clientWidth - 8);
  }

  private draw(i: number): void {
    const c: Curve | undefined = this.fit?.runs[i];
    if (!c) return;
    this.destroy();
    for (const b of this.chooser.querySelectorAll("button"))
      b.setAttribute("aria-pressed", String(b.dataset.fitRun === c.run_id));
    this.el.dataset.run = c.run_id;
    this.el.dataset.points = String(c.t_s.length);
    const specs = [
      {
        id: "angle",
        title: `angle φ (°) · fit ${fmt(c.fit_pct.angle_rad, 1, "%")}`,
        y: deg(c.angle_rad),
        model: deg(c.angle_model_rad),
      },
      {
        id: "dp",
        title: `Δp (kg/cm²) · fit ${fmt(c.fit_pct.dp_kgcm2, 1, "%")}`,
        y: c.dp_kgcm2,
        model: c.dp_model_kgcm2,
      },
    ];
    for (const s of specs) {
      const box = h("div", { class: "plot", "data-fit-chart": s.id });
      this.charts.append(box);
      const opts: uPlot.Options = {
        title: s.title,
        width: this.width(),
        height: HEIGHT,
        scales: { x: { time: false } },
        axes: [{ label: "t (s)", size: 36 }, { size: 56 }],
        series: [
          { label: "t (s)" },
          { label: "measured", stroke: MEASURED, width: 1.2 },
          { label: "model", stroke: MODEL, width: 1.2, dash: [6, 4] },
        ],
      };
      this.plots.push(new uPlot(opts, [c.t_s, s.y, s.model] as uPlot.AlignedData, box));
    }
  }
}
