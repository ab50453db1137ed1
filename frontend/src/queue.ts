// Queue: the server's experiment queue. What runs and what it waits for, the queued entries with
// their ETA (reorder, remove), pause, resume, abort, clear; a campaign file added from disk (the
// server parses and checks it) or an experiment from the launcher; the history; a campaign's
// results (each item's metrics over its repeats, mean ± spread). It refreshes on `queue` events.
import { api, errorText, must, type Answer, type Schemas } from "./api/client";
import { fieldLabel, loadFacts } from "./api/facts";
import uPlot from "uplot";
import { coalesce, fmt, h, toast } from "./dom";
import { overlayRuns } from "./overlay";

type Entry = Answer<Schemas["QueueEntryPublic"]>;
type Queue = Answer<Schemas["QueuePublic"]>;
type Summary = Answer<Schemas["CampaignSummary"]>;

/** Seconds as h:mm:ss (or m:ss). */
export function clock(seconds: number): string {
  const s = Math.max(0, Math.round(seconds));
  const hh = Math.floor(s / 3600);
  const mm = Math.floor((s % 3600) / 60);
  const ss = String(s % 60).padStart(2, "0");
  return hh ? `${hh}:${String(mm).padStart(2, "0")}:${ss}` : `${mm}:${ss}`;
}

/** The cells the queue's table and its history share: entry, campaign, item [repeat/of], plan. */
function entryCells(e: Entry): HTMLTableCellElement[] {
  return [
    h("td", {}, String(e.entry_id)),
    h("td", {}, e.campaign),
    h("td", {}, `${e.item} [${e.repeat + 1}/${e.repeats}]`),
    h("td", {}, `${e.plan} with ${e.controller}`),
  ];
}

const SUMMARY_METRICS = ["rise_time_s", "overshoot_pct", "settling_time_s", "iae", "max_abs_error_rad"];

export class QueuePanel {
  private readonly state = h("span", { id: "queue-state", class: "badge" });
  private readonly status = h("span", { id: "queue-status", class: "muted" });
  private readonly eta = h("span", { id: "queue-eta", class: "readout" });
  private readonly table = h("table", { class: "runs", id: "queue-table" });
  private readonly history = h("table", { class: "runs", id: "queue-history" });
  private readonly campaigns = h("select", { id: "queue-campaign", "aria-label": "campaign" });
  private readonly summary = h("div", { id: "queue-summary" });
  private readonly overlays = h("div", { id: "queue-overlays" });
  private plots: uPlot[] = [];
  private readonly file = h("input", { type: "file", id: "queue-file", accept: ".yaml,.yml,.json", hidden: true });
  private current: Queue | null = null;
  private readonly progress = h("progress", { id: "queue-progress", max: 1, value: 0 });

  constructor(root: HTMLElement) {
    this.file.addEventListener("change", () => void this.addFile());
    this.campaigns.addEventListener("change", () => void this.showSummary());
    const action = (name: "pause" | "resume" | "abort" | "clear", label: string, cls = "") =>
      h("button", { id: `queue-${name}`, class: cls, onclick: () => void this.act(name) }, label);
    root.append(
      h(
        "div",
        { class: "row" },
        h("h2", {}, "Queue"),
        this.state,
        this.eta,
        action("pause", "Pause"),
        action("resume", "Resume", "primary"),
        action("abort", "Abort run"),
        action("clear", "Clear queued"),
        h("button", { id: "queue-add-file", onclick: () => this.file.click() }, "Add campaign file…"),
        this.file,
      ),
      h("div", { class: "row" }, this.status),
      h("div", { class: "table-wrap" }, this.table),
      h("h3", {}, "History"),
      h("div", { class: "table-wrap" }, this.history),
      h("h3", {}, "Campaign results"),
      h("div", { class: "row" }, this.campaigns),
      this.summary,
      this.overlays,
    );
  }

  /** The active entry's run progressing (a `run_progress` event: its share done, 0–1). */
  showProgress(run: number): void {
    this.progress.value = run;
  }

  /** One at a time (`coalesce`): each server event asks for one. */
  readonly refresh = coalesce(() => this.refreshNow());

  private async refreshNow(): Promise<void> {
    const r = await api.GET("/api/queue");
    if (!r.data) return;
    this.current = r.data;
    this.render(r.data);
    const done = must(await api.GET("/api/queue/history", { params: { query: { limit: 50 } } }));
    this.history.replaceChildren(
      h(
        "thead",
        {},
        h(
          "tr",
          {},
          ...["entry", "campaign", "item", "plan", "status", "run", "why", "ended"].map((c) => h("th", {}, c)),
        ),
      ),
      h(
        "tbody",
        {},
        ...done.map((e) =>
          h(
            "tr",
            { "data-entry": e.entry_id, "data-status": e.status },
            ...entryCells(e),
            h("td", { "data-col": "status" }, e.status),
            h("td", {}, e.run_id ?? "—"),
            h("td", {}, e.detail ?? ""),
            h("td", {}, e.finished_utc?.slice(11, 19) ?? ""),
          ),
        ),
      ),
    );
    await this.fillCampaigns();
  }

  private render(q: Queue): void {
    const running = !q.paused && !q.stopped;
    this.state.textContent = q.stopped ? `stopped: ${q.stopped}` : q.paused ? "paused" : "running";
    this.state.dataset.state = q.stopped ? "stopped" : q.paused ? "paused" : "running";
    this.status.textContent = q.status;
    this.eta.textContent = q.queued.length || q.active ? `${q.queued.length} queued · ETA ${clock(q.eta_s)}` : "empty";
    const rows = [...(q.active ? [q.active] : []), ...q.queued];
    this.table.replaceChildren(
      h(
        "thead",
        {},
        h("tr", {}, ...["entry", "campaign", "item", "plan", "length", "status", ""].map((c) => h("th", {}, c))),
      ),
      h("tbody", {}, ...rows.map((e, i) => this.row(e, q.active ? i - 1 : i, rows.length - (q.active ? 1 : 0)))),
    );
    for (const id of ["queue-pause", "queue-resume", "queue-abort", "queue-clear"] as const) {
      const b = document.getElementById(id) as HTMLButtonElement | null;
      if (!b) continue;
      if (id === "queue-pause") b.disabled = !running;
      if (id === "queue-resume") b.disabled = running;
      if (id === "queue-abort") b.disabled = !q.active;
      if (id === "queue-clear") b.disabled = q.queued.length === 0;
    }
  }

  /** One entry's row; a queued one (its place `index` of `n`) can move up, down, or go. */
  private row(e: Entry, index: number, n: number): HTMLTableRowElement {
    const queued = e.status === "queued";
    const move = (to: number, label: string, title: string) =>
      h(
        "button",
        { class: "link", title, disabled: to < 0 || to >= n, onclick: () => void this.move(e.entry_id, to) },
        label,
      );
    return h(
      "tr",
      { "data-entry": e.entry_id, "data-status": e.status },
      ...entryCells(e),
      h("td", {}, fmt(e.duration_s, 1, "s")),
      h(
        "td",
        { "data-col": "status" },
        e.run_id ? `${e.status} (${e.run_id})` : e.status,
        e.status === "running" ? this.progress : null,
      ),
      h(
        "td",
        {},
        queued ? move(index - 1, "↑", "run it earlier") : null,
        queued ? move(index + 1, "↓", "run it later") : null,
        queued
          ? h(
              "button",
              {
                class: "link",
                "data-remove": e.entry_id,
                title: "take it out",
                onclick: () => void this.remove(e.entry_id),
              },
              "✕",
            )
          : null,
      ),
    );
  }

  private async act(name: "pause" | "resume" | "abort" | "clear"): Promise<void> {
    const r = await api.POST(`/api/queue/${name}`, {});
    if (r.error || !r.data) return toast(`queue ${name}: ${errorText(r.error)}`, "error");
    this.render(r.data);
  }

  private async move(entryId: number, index: number): Promise<void> {
    const r = await api.PUT("/api/queue/entries/{entry_id}", {
      params: { path: { entry_id: entryId } },
      body: { index },
    });
    if (r.error || !r.data) return toast(`queue: ${errorText(r.error)}`, "error");
    this.render(r.data);
  }

  private async remove(entryId: number): Promise<void> {
    const r = await api.DELETE("/api/queue/entries/{entry_id}", { params: { path: { entry_id: entryId } } });
    if (r.error || !r.data) return toast(`queue: ${errorText(r.error)}`, "error");
    this.render(r.data);
  }

  /** The picked file's text goes to the server, which parses it as `softarm queue add` does. */
  private async addFile(): Promise<void> {
    const f = this.file.files?.[0];
    this.file.value = "";
    if (!f) return;
    const r = await api.POST("/api/queue/file", { body: { text: await f.text(), filename: f.name } });
    if (r.error || !r.data) return toast(`campaign ${f.name}: ${errorText(r.error)}`, "error");
    toast(`campaign ${r.data.campaign_id}: ${r.data.entries.length} runs queued`);
    await this.refresh();
  }

  /** Queue one experiment `repeat` times (the launcher's Queue button). */
  async addExperiment(item: Schemas["CampaignItem"], name: string): Promise<void> {
    const r = await api.POST("/api/queue", { body: { name, items: [item] } });
    if (r.error || !r.data) return toast(`queue: ${errorText(r.error)}`, "error");
    toast(`${r.data.entries.length} run(s) queued`);
    if (this.current) await this.refresh();
  }

  private async fillCampaigns(): Promise<void> {
    const list = must(await api.GET("/api/queue/campaigns"));
    const keep = this.campaigns.value;
    this.campaigns.replaceChildren(
      h("option", { value: "" }, list.length ? "pick a campaign…" : "no campaigns yet"),
      ...list.map((c) =>
        h("option", { value: c.campaign_id, selected: c.campaign_id === keep }, `${c.name} (${c.campaign_id})`),
      ),
    );
    if (keep) await this.showSummary();
  }

  /** The picked campaign's table and overlays, one drawing at a time (`coalesce`). */
  private readonly showSummary = coalesce(() => this.showSummaryNow());

  private async showSummaryNow(): Promise<void> {
    const id = this.campaigns.value;
    if (!id) return void this.summary.replaceChildren();
    const r = await api.GET("/api/queue/campaigns/{campaign_id}", { params: { path: { campaign_id: id } } });
    if (!r.data) return void this.summary.replaceChildren(h("p", { class: "muted" }, errorText(r.error)));
    await loadFacts();
    this.summary.replaceChildren(this.summaryTable(r.data));
    await this.drawOverlays(r.data);
  }

  /** One overlay per plan kind: every completed run of the campaign's items of that kind. */
  private async drawOverlays(s: Summary): Promise<void> {
    for (const p of this.plots) p.destroy();
    this.plots = [];
    this.overlays.replaceChildren();
    const byPlan = new Map<string, { runId: string; label: string }[]>();
    for (const it of s.items)
      for (const r of it.runs)
        if (r.status === "completed" && r.run_id)
          byPlan.set(it.plan, [
            ...(byPlan.get(it.plan) ?? []),
            { runId: r.run_id, label: `${it.controller} item ${it.item}` },
          ]);
    for (const [plan, runs] of byPlan) {
      const box = h("div", { class: "overlay", "data-plan": plan });
      this.overlays.append(box);
      const plot = await overlayRuns(box, runs, `${s.name}: every completed ${plan} run, angle (°)`, null);
      if (plot) this.plots.push(plot);
    }
  }

  private summaryTable(s: Summary): HTMLTableElement {
    const cell = (m: Record<string, number | null> | undefined, digits: number): string => {
      if (!m || m.mean === null || m.mean === undefined) return "—";
      return m.std === null || m.std === undefined
        ? fmt(m.mean, digits)
        : `${fmt(m.mean, digits)} ± ${fmt(m.std, digits)}`;
    };
    return h(
      "table",
      { class: "runs", id: "queue-summary-table" },
      h(
        "thead",
        {},
        h(
          "tr",
          {},
          h("th", {}, "item"),
          h("th", {}, "plan"),
          h("th", {}, "runs"),
          ...SUMMARY_METRICS.map((m) => h("th", {}, fieldLabel("RunMetrics", m))),
        ),
      ),
      h(
        "tbody",
        {},
        ...s.items.map((it) =>
          h(
            "tr",
            { "data-item": it.item },
            h("td", {}, String(it.item)),
            h("td", {}, `${it.plan} with ${it.controller}`),
            h("td", {}, `${it.runs.filter((r) => r.status === "completed").length}/${it.repeats}`),
            ...SUMMARY_METRICS.map((m) => h("td", { "data-metric": m }, cell(it.metrics[m], 3))),
          ),
        ),
      ),
    );
  }
}
