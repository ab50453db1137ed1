// Runs: a sortable, filterable table of the catalog with the metrics; overlay two or more
// runs on one plot (as the paper's Figs. 12 and 18); download CSV or HDF5; replay one in 3D.
import uPlot from "uplot";
import { api, must, type Schemas } from "./api/client";
import { fieldLabel, loadFacts } from "./api/facts";
import { coalesce, fmt, h, toast } from "./dom";
import { overlayRuns } from "./overlay";
import { DEG } from "./units";

type Run = Schemas["RunPublic"];
interface Column {
  key: string;
  label: string;
  get: (r: Run) => number | string | null;
  show: (r: Run) => string;
}

/** A metric's column, labelled from the server's schema ("rise time (s)"); `scale` and `unit`
 * show it in another unit (an angle in °). A metric the run lacks shows "—", never a blank. */
const metric = (name: string, digits = 3, scale = 1, unit?: string): Column => {
  const value = (r: Run): number | null => {
    const v = r.metrics[name];
    return typeof v === "number" ? v * scale : null;
  };
  return { key: name, label: fieldLabel("RunMetrics", name, unit), get: value, show: (r) => fmt(value(r), digits) };
};

/** The table's columns (built once the schema's facts are loaded). */
const columns = (): [Column, ...Column[]] => [
  { key: "run_id", label: "run", get: (r) => r.run_id, show: (r) => r.run_id },
  { key: "plan_kind", label: "plan", get: (r) => r.plan_kind, show: (r) => r.plan_kind },
  { key: "controller", label: "controller", get: (r) => r.controller, show: (r) => r.controller },
  { key: "status", label: "status", get: (r) => r.status, show: (r) => r.status },
  {
    key: "duration_s",
    label: fieldLabel("RunPublic", "duration_s"),
    get: (r) => r.duration_s ?? null,
    show: (r) => fmt(r.duration_s, 2),
  },
  metric("rise_time_s"),
  metric("overshoot_pct", 1),
  metric("settling_time_s"),
  metric("max_abs_error_rad", 2, DEG, "°"),
  metric("iae", 4),
];

/** A channel of a run's signals (the server gives t_s and every one asked: a missing one is a bug). */
export class RunsPanel {
  private runs: Run[] = [];
  private cols: [Column, ...Column[]] = columns();
  private sortKey = "run_id";
  private sortAsc = false;
  private readonly selected = new Set<string>();
  private readonly filterPlan = h("select", { id: "runs-plan", "aria-label": "plan filter" });
  private readonly filterController = h("select", { id: "runs-controller", "aria-label": "controller filter" });
  private readonly filterCampaign = h("select", { id: "runs-campaign", "aria-label": "campaign filter" });
  private readonly filterText = h("input", {
    type: "search",
    id: "runs-search",
    placeholder: "filter…",
    "aria-label": "filter runs",
  });
  private readonly table = h("table", { class: "runs", id: "runs-table" });
  private readonly overlayBox = h("div", { class: "overlay", id: "overlay" });
  private overlay: uPlot | null = null;
  /** A run's "Replay 3D" was clicked. */
  onReplay: (runId: string) => void = () => undefined;

  constructor(root: HTMLElement) {
    for (const el of [this.filterPlan, this.filterController, this.filterCampaign])
      el.addEventListener("change", () => this.render());
    this.filterText.addEventListener("input", () => this.render());
    root.append(
      h(
        "div",
        { class: "row" },
        h("h2", {}, "Runs"),
        this.filterPlan,
        this.filterController,
        this.filterCampaign,
        this.filterText,
        h("button", { id: "runs-refresh", onclick: () => void this.refresh() }, "Refresh"),
        h(
          "button",
          { id: "runs-overlay", class: "primary", onclick: () => void this.drawOverlay() },
          "Overlay selected",
        ),
      ),
      h("div", { class: "table-wrap" }, this.table),
      this.overlayBox,
    );
  }

  /** One at a time (`coalesce`): each server event asks for one. */
  readonly refresh = coalesce(() => this.refreshNow());

  private async refreshNow(): Promise<void> {
    await loadFacts();
    this.cols = columns();
    this.runs = must(await api.GET("/api/runs", { params: { query: { limit: 500 } } }));
    const fill = (sel: HTMLSelectElement, values: string[], all: string) => {
      const keep = sel.value;
      sel.replaceChildren(
        h("option", { value: "" }, all),
        ...values.map((v) => h("option", { value: v, selected: v === keep }, v)),
      );
    };
    fill(this.filterPlan, [...new Set(this.runs.map((r) => r.plan_kind))].sort(), "all plans");
    fill(this.filterController, [...new Set(this.runs.map((r) => r.controller))].sort(), "all controllers");
    fill(
      this.filterCampaign,
      [...new Set(this.runs.flatMap((r) => (r.campaign_id ? [r.campaign_id] : [])))].sort().reverse(),
      "all campaigns",
    );
    this.render();
  }

  private visible(): Run[] {
    const text = this.filterText.value.trim().toLowerCase();
    const col = this.cols.find((c) => c.key === this.sortKey) ?? this.cols[0];
    return this.runs
      .filter((r) => !this.filterPlan.value || r.plan_kind === this.filterPlan.value)
      .filter((r) => !this.filterController.value || r.controller === this.filterController.value)
      .filter((r) => !this.filterCampaign.value || r.campaign_id === this.filterCampaign.value)
      .filter((r) => !text || this.cols.some((c) => c.show(r).toLowerCase().includes(text)))
      .sort((a, b) => {
        const x = col.get(a);
        const y = col.get(b);
        if (x === y) return 0;
        if (x === null) return 1;
        if (y === null) return -1;
        return (x < y ? -1 : 1) * (this.sortAsc ? 1 : -1);
      });
  }

  private render(): void {
    const head = h(
      "tr",
      {},
      ...this.cols.map((c) =>
        h(
          "th",
          {
            "data-sort": c.key,
            class: c.key === this.sortKey ? (this.sortAsc ? "asc" : "desc") : "",
            onclick: () => {
              this.sortAsc = c.key === this.sortKey ? !this.sortAsc : true;
              this.sortKey = c.key;
              this.render();
            },
          },
          c.label,
        ),
      ),
      h("th", {}, "data"),
    );
    // The run's cell holds its overlay box and stays pinned while the table scrolls sideways.
    const rows = this.visible().map((r) =>
      h(
        "tr",
        { "data-run": r.run_id },
        ...this.cols.map((c) =>
          c.key !== "run_id"
            ? h("td", { "data-col": c.key }, c.show(r))
            : h(
                "td",
                { "data-col": c.key },
                h("input", {
                  type: "checkbox",
                  checked: this.selected.has(r.run_id),
                  "aria-label": `overlay ${r.run_id}`,
                  title: "overlay this run",
                  onchange: (ev: Event) =>
                    (ev.target as HTMLInputElement).checked
                      ? this.selected.add(r.run_id)
                      : this.selected.delete(r.run_id),
                }),
                " ",
                r.run_id,
              ),
        ),
        h(
          "td",
          {},
          h("a", { href: `/api/runs/${r.run_id}/data?format=csv`, download: `${r.run_id}.csv` }, "CSV"),
          " ",
          h("a", { href: `/api/runs/${r.run_id}/data?format=hdf5`, download: `${r.run_id}.h5` }, "HDF5"),
          " ",
          r.status === "running"
            ? null
            : h(
                "button",
                {
                  class: "link",
                  "data-replay": r.run_id,
                  title: "watch this run in the 3D view: time slider, play/pause, speed",
                  onclick: () => this.onReplay(r.run_id),
                },
                "Replay 3D",
              ),
        ),
      ),
    );
    this.table.replaceChildren(h("thead", {}, head), h("tbody", {}, ...rows));
  }

  /** Angle of every selected run against its own time, with the first run's reference. */
  async drawOverlay(): Promise<void> {
    const ids = [...this.selected];
    if (ids.length < 1) return toast("overlay: select runs in the table first", "error");
    const runsById = new Map(this.runs.map((r) => [r.run_id, r]));
    const runs = ids.map((id) => ({ runId: id, label: `${runsById.get(id)?.controller ?? ""} ${id}` }));
    this.overlay = await overlayRuns(this.overlayBox, runs, "Runs overlaid: angle (°)", this.overlay);
  }
}
