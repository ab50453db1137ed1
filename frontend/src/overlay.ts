// Runs overlaid on one plot: each run's angle against its own run time, the first run's reference
// dashed (as the paper's Figs. 12 and 18). The Runs tab's selection and a campaign's plans use it.
import uPlot from "uplot";
import { api, must, type Schemas } from "./api/client";
import { DEG } from "./units";

const COLORS = ["#1f6feb", "#d1242f", "#2da44e", "#8250df", "#bf8700", "#0a3069"];

export interface OverlaidRun {
  runId: string;
  label: string;
}

function channel(sig: Schemas["RunSignals"], name: string): (number | null)[] {
  const values = sig.channels[name];
  if (!values) throw new Error(`run ${sig.run_id}: no ${name} in its signals`);
  return values;
}

/** Draw `runs` into `box` (replacing `previous`); the new plot, or null when there is no run. */
export async function overlayRuns(
  box: HTMLElement,
  runs: readonly OverlaidRun[],
  title: string,
  previous: uPlot | null,
): Promise<uPlot | null> {
  const signals = await Promise.all(
    runs.map(async (r) =>
      must(
        await api.GET("/api/runs/{run_id}/signals", {
          params: { path: { run_id: r.runId }, query: { channels: "reference_rad,angle_rad", max_samples: 3000 } },
        }),
      ),
    ),
  );
  const [first] = signals;
  if (!first) return previous;
  // Put every run on the first run's time base (they share the 2 kHz clock from their start).
  const base = channel(first, "t_s").map((v) => v ?? NaN);
  const at = (sig: Schemas["RunSignals"], name: string) => {
    const t = channel(sig, "t_s").map((v) => v ?? NaN);
    const y = channel(sig, name).map((v) => (v ?? NaN) * DEG);
    // A run without samples: every point a gap (NaN compares false).
    const start = t[0] ?? NaN;
    const end = t[t.length - 1] ?? NaN;
    let j = 0;
    return base.map((tb) => {
      while (j < t.length - 1 && (t[j + 1] ?? Infinity) <= tb) j++;
      return tb >= start && tb <= end ? (y[j] ?? null) : null;
    });
  };
  const series: uPlot.Series[] = [
    { label: "t (s)" },
    { label: "reference (°)", stroke: "#999", dash: [4, 4] },
    ...runs.map((r, i) => ({ label: `${r.label} (°)`, stroke: COLORS[i % COLORS.length], width: 1.5 })),
  ];
  const data = [base, at(first, "reference_rad"), ...signals.map((s) => at(s, "angle_rad"))] as uPlot.AlignedData;
  previous?.destroy();
  const plot = new uPlot(
    {
      title,
      width: Math.max(400, box.clientWidth - 8),
      height: 260,
      scales: { x: { time: false } },
      axes: [{ label: "run time (s)" }, { label: "°" }],
      series,
    },
    data,
    box,
  );
  box.dataset.series = String(runs.length);
  return plot;
}
