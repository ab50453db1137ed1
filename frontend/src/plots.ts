// The live plots (uPlot): angle and reference; Δp and the muscle pressures; torque estimate
// against measured; tracking error; and, while the adaptive PI-MBPI runs, its estimate's
// convergence. Pause, drag-zoom and a selectable time window.
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import type { SampleStore } from "./store";
import { DEG } from "./units";

const PLOT_HEIGHT = 128; // four plots and their legends fit a 1280×800 screen
const MAX_DRAW_HZ = 30; // the charts' redraws per second at most (a 50 Hz telemetry: every other frame or so)

interface PlotSpec {
  id: string;
  title: string;
  unit: string;
  channels: string[];
  labels: string[];
  colors: string[];
  /** From the channels' window arrays to the plotted series (null: a gap). */
  map: (cols: Float64Array[]) => (Float64Array | (number | null)[])[];
  /** Whether to show the plot for this window (default: always). */
  when?: (cols: Float64Array[]) => boolean;
}

const deg = (a: Float64Array) => a.map((v) => v * DEG);

/** A plot's i-th channel window (the store gives one per channel asked: a missing one is a bug). */
function column(cols: Float64Array[], i: number): Float64Array {
  const c = cols[i];
  if (!c) throw new Error(`plot: no window for channel ${i}`);
  return c;
}

export const PLOTS: PlotSpec[] = [
  {
    id: "angle",
    title: "Joint angle",
    unit: "°",
    channels: ["reference_rad", "angle_rad"],
    labels: ["reference (°)", "angle φ (°)"],
    colors: ["#888", "#1f6feb"],
    map: (cols) => [deg(column(cols, 0)), deg(column(cols, 1))],
  },
  {
    id: "pressure",
    title: "Pressures",
    unit: "kg/cm²",
    channels: ["dp_cmd_kgcm2", "p1_kgcm2", "p2_kgcm2"],
    labels: ["Δp command (kg/cm²)", "p₁ (kg/cm²)", "p₂ (kg/cm²)"],
    colors: ["#d1242f", "#2da44e", "#bf8700"],
    map: (cols) => cols,
  },
  {
    id: "torque",
    title: "Torque",
    unit: "N·m",
    channels: ["torque_est_nm", "torque_meas_nm", "torque_ref_nm"],
    labels: ["estimate (N·m)", "measured (N·m)", "reference (N·m)"],
    colors: ["#8250df", "#0a3069", "#aaa"],
    map: (cols) => cols,
  },
  {
    id: "error",
    title: "Tracking error",
    unit: "°",
    channels: ["reference_rad", "angle_rad"],
    labels: ["reference − angle (°)"],
    colors: ["#cf222e"],
    map: (cols) => {
      const a = column(cols, 1);
      return [column(cols, 0).map((v, i) => (v - (a[i] ?? NaN)) * DEG)];
    },
  },
  {
    id: "estimate",
    title: "A r² estimate",
    unit: "× model",
    channels: ["adapt_A_ratio"],
    labels: ["A r² estimated (× the model's)"],
    colors: ["#9a6700"],
    // NaN (the samples from before the switch) as a gap: uPlot's range would be NaN otherwise.
    map: (cols) => cols.map((c) => Array.from(c, (v) => (Number.isFinite(v) ? v : null))),
    // Only while the adaptive PI-MBPI runs: the channel is NaN under every other law.
    when: ([ratio]) => ratio !== undefined && ratio.length > 0 && Number.isFinite(ratio[ratio.length - 1]),
  },
];

export class LivePlots {
  private plots: { spec: PlotSpec; plot: uPlot }[] = [];
  windowS = 10;
  paused = false;
  /** Set when what is drawn changes without new samples (the window's length, a resize). */
  stale = false;
  onPauseChange: (paused: boolean) => void = () => {};

  constructor(
    private readonly root: HTMLElement,
    private readonly store: SampleStore,
  ) {
    for (const spec of PLOTS) {
      const box = document.createElement("div");
      box.className = "plot";
      box.dataset.plot = spec.id;
      box.hidden = spec.when !== undefined; // shown by draw() when its data say so
      root.appendChild(box);
      const opts: uPlot.Options = {
        width: this.width(),
        height: PLOT_HEIGHT,
        scales: { x: { time: false } },
        axes: [{ size: 28 }, { label: `${spec.title} (${spec.unit})`, size: 60, labelSize: 16 }],
        series: [{ label: "t (s)" }, ...spec.labels.map((label, i) => ({ label, stroke: spec.colors[i], width: 1.5 }))],
        cursor: { drag: { x: true, y: false } },
        hooks: {
          setSelect: [(u) => (u.select.width > 0 ? this.setPaused(true) : undefined)],
        },
        legend: { live: true },
      };
      const plot = new uPlot(opts, [[], ...spec.labels.map(() => [])], box);
      box.addEventListener("dblclick", () => this.setPaused(false));
      this.plots.push({ spec, plot });
    }
    window.addEventListener("resize", () => {
      this.plots.forEach(({ plot }) => plot.setSize({ width: this.width(), height: PLOT_HEIGHT }));
      this.stale = true;
    });
    // Drawn only while on screen: hidden behind another tab, five charts redrawn at 60 Hz cost the
    // browser most of a core (measured: 108 % of a core with the Calibration tab shown). On screen,
    // only when a frame brought new samples, and at most MAX_DRAW_HZ: the telemetry comes at 50 Hz,
    // an animation frame at 60 or more, and every draw of five charts costs the browser's one thread.
    let drawnAt = -Infinity;
    let drawnHead = -1;
    const frame = (now: number) => {
      const fresh = this.store.written !== drawnHead || this.stale;
      if (!this.paused && fresh && now - drawnAt >= 1000 / MAX_DRAW_HZ && this.root.offsetParent !== null) {
        this.draw();
        drawnAt = now;
        drawnHead = this.store.written;
        this.stale = false;
      }
      requestAnimationFrame(frame);
    };
    requestAnimationFrame(frame);
  }

  private width(): number {
    return Math.max(400, this.root.clientWidth - 8);
  }

  setPaused(paused: boolean): void {
    this.paused = paused;
    this.onPauseChange(paused);
  }

  /** Points drawn in the last frame, per plot (the tests read it to see the plots move). */
  /** The newest time the charts show (s): what the last draw reached. */
  drawnUpTo(): number {
    const t = this.plots[0]?.plot.data[0];
    return t?.length ? (t[t.length - 1] ?? NaN) : NaN;
  }

  points(): Record<string, number> {
    return Object.fromEntries(this.plots.map(({ spec, plot }) => [spec.id, plot.data[0]?.length ?? 0]));
  }

  draw(): void {
    for (const { spec, plot } of this.plots) {
      const [t, ...cols] = this.store.window(["t_s", ...spec.channels], this.windowS);
      if (!t || t.length === 0) continue;
      const box = plot.root.parentElement;
      const shown = spec.when ? spec.when(cols) : true;
      if (box) box.hidden = !shown;
      if (!shown) continue;
      plot.setData([t, ...spec.map(cols)] as uPlot.AlignedData);
    }
  }
}
