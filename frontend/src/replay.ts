// The 3D view's replay of a recorded run: a transport (play/pause, a time slider, speed, back to
// live) over the server's replay state, which every panel and the 3D view share, and the run's
// angle and Δp plotted with a cursor at the time the 3D view shows. The clock runs here from the
// last state (an answer or a `replay` event): only a seek, a pause or a change of speed is sent.
import uPlot from "uplot";
import { api, errorText, type Answer, type Schemas } from "./api/client";
import { fmt, h, toast } from "./dom";
import { DEG } from "./units";

type State = Answer<Schemas["ReplayState"]>;
const LIVE: State = { active: false, run_id: null, t_s: 0, duration_s: 0, playing: false, speed: 1, version: 0 };
const SPEEDS = [0.25, 0.5, 1, 2, 4, 8];
/** While the slider is dragged, seeks are sent at most this often. */
const SEEK_EVERY_MS = 100;

export class ReplayPanel {
  private state: State = LIVE;
  private anchorMs = 0; // performance.now() when state.t_s held
  private plot: uPlot | null = null;
  private plotRun: string | null = null;
  private dragging = false;
  private lastSeekMs = 0;
  private frame = 0;
  /** Called when a replay starts from this panel (the 3D tab is shown). */
  onStart: () => void = () => undefined;

  private readonly title = h("strong", { id: "replay-title" });
  private readonly playBtn = h("button", { id: "replay-play", class: "primary", onclick: () => void this.toggle() });
  private readonly slider = h("input", {
    id: "replay-slider",
    type: "range",
    min: 0,
    max: 1,
    step: 0.001,
    value: 0,
    "aria-label": "replay time",
  });
  private readonly time = h("span", { id: "replay-time", class: "readout" });
  private readonly speedSel = h(
    "select",
    { id: "replay-speed", "aria-label": "replay speed" },
    ...SPEEDS.map((s) => h("option", { value: s, selected: s === 1 }, `${s}×`)),
  );
  private readonly bar = h(
    "div",
    { class: "plot-toolbar replay-bar", id: "replay-bar", hidden: true },
    this.title,
    this.playBtn,
    this.slider,
    this.time,
    this.speedSel,
    h("button", { id: "replay-live", onclick: () => void this.live() }, "Back to live"),
  );
  private readonly plotBox = h("div", { class: "replay-plot", id: "replay-plot", hidden: true });
  private readonly cursor = h("div", { class: "replay-cursor", id: "replay-cursor" });

  /** The transport above the 3D view (`bar`) and the run's plot below it (`plotBox`). */
  constructor(
    private readonly tab: HTMLElement,
    above: HTMLElement,
    below: HTMLElement,
  ) {
    above.after(this.bar);
    below.after(this.plotBox);
    this.slider.addEventListener("pointerdown", () => (this.dragging = true));
    this.slider.addEventListener("input", () => {
      this.showTime(Number(this.slider.value));
      const now = performance.now();
      if (now - this.lastSeekMs >= SEEK_EVERY_MS) {
        this.lastSeekMs = now;
        void this.send({ t_s: Number(this.slider.value) });
      }
    });
    this.slider.addEventListener("change", () => {
      this.dragging = false;
      void this.send({ t_s: Number(this.slider.value) });
    });
    this.speedSel.addEventListener("change", () => void this.send({ speed: Number(this.speedSel.value) }));
  }

  get active(): boolean {
    return this.state.active;
  }

  /** The run time the 3D view shows now (the same clock the viewer runs). */
  nowS(): number {
    const s = this.state;
    if (!s.active) return 0;
    const t = s.t_s + (s.playing ? (s.speed * (performance.now() - this.anchorMs)) / 1000 : 0);
    return Math.min(t, s.duration_s);
  }

  private playing(): boolean {
    return this.state.playing && this.nowS() < this.state.duration_s;
  }

  /** A state from the server (its answer or a `replay` event); `fresh` takes it whatever its
   * version (a restarted server counts from 0 again). */
  apply(s: State, fresh = false): void {
    if (!fresh && s.version < this.state.version) return; // an older answer overtaken by an event
    this.state = s;
    this.anchorMs = performance.now();
    this.tab.classList.toggle("replaying", s.active);
    this.bar.hidden = !s.active;
    this.plotBox.hidden = !s.active;
    if (!s.active) {
      window.cancelAnimationFrame(this.frame);
      return;
    }
    this.title.textContent = `REPLAY ${s.run_id ?? ""}`;
    this.slider.max = String(s.duration_s);
    if (![...this.speedSel.options].some((o) => Number(o.value) === s.speed))
      this.speedSel.append(h("option", { value: s.speed }, `${s.speed}×`)); // another client's speed
    this.speedSel.value = String(s.speed);
    if (s.run_id && s.run_id !== this.plotRun) void this.loadPlot(s.run_id);
    window.cancelAnimationFrame(this.frame);
    this.frame = window.requestAnimationFrame(this.tick);
  }

  async refresh(): Promise<void> {
    const r = await api.GET("/api/viewer/replay");
    if (r.data) this.apply(r.data, true);
  }

  /** Replay `runId` in the 3D view from its start. */
  async start(runId: string): Promise<void> {
    // The 3D tab at once, saying what it loads: the click is seen to take, however long the answer.
    this.onStart();
    this.title.textContent = `loading ${runId}…`;
    this.bar.hidden = false;
    const r = await api.PUT("/api/viewer/replay", {
      body: { run_id: runId, t_s: 0, playing: true, speed: Number(this.speedSel.value) },
    });
    if (r.error || !r.data) {
      this.apply(this.state, true); // the transport as it was (live, or the replay before)
      return toast(`replay: ${errorText(r.error)}`, "error");
    }
    this.apply(r.data);
  }

  private async send(change: { t_s?: number; playing?: boolean; speed?: number }): Promise<void> {
    const s = this.state;
    if (!s.active || !s.run_id) return;
    const body = { run_id: s.run_id, t_s: this.nowS(), playing: this.playing(), speed: s.speed, ...change };
    const r = await api.PUT("/api/viewer/replay", { body });
    if (r.error || !r.data) return toast(`replay: ${errorText(r.error)}`, "error");
    this.apply(r.data);
  }

  private async toggle(): Promise<void> {
    if (this.playing()) return this.send({ playing: false });
    const atEnd = this.nowS() >= this.state.duration_s;
    return this.send({ playing: true, ...(atEnd ? { t_s: 0 } : {}) });
  }

  private async live(): Promise<void> {
    const r = await api.DELETE("/api/viewer/replay", {});
    if (r.data) this.apply(r.data);
  }

  private showTime(t: number): void {
    this.time.textContent = `t ${fmt(t, 2)} of ${fmt(this.state.duration_s, 2, "s")}`;
    const u = this.plot;
    if (u) {
      const x = u.valToPos(t, "x");
      this.cursor.style.transform = `translateX(${Number.isFinite(x) ? x : -10}px)`;
      this.cursor.dataset.t = t.toFixed(4);
    }
  }

  private readonly tick = (): void => {
    if (!this.state.active) return;
    const t = this.nowS();
    if (!this.dragging) {
      this.slider.value = String(t);
      this.showTime(t);
    }
    const playing = this.playing();
    this.playBtn.textContent = playing ? "Pause" : "Play";
    this.playBtn.setAttribute("aria-pressed", String(playing));
    this.frame = window.requestAnimationFrame(this.tick);
  };

  /** The run's reference, angle (°) and Δp (kg/cm²) against run time, the cursor over them. */
  private async loadPlot(runId: string): Promise<void> {
    this.plotRun = runId;
    this.plot?.destroy();
    this.plot = null; // never the previous run's plot under this one's title
    const r = await api.GET("/api/runs/{run_id}/signals", {
      params: {
        path: { run_id: runId },
        query: { channels: "reference_rad,angle_rad,dp_cmd_kgcm2", max_samples: 3000 },
      },
    });
    if (this.plotRun !== runId) return; // another run was picked meanwhile
    if (!r.data) {
      this.plotRun = null;
      this.plotBox.replaceChildren(h("p", { class: "muted" }, `the run's signals: ${errorText(r.error)}`));
      return;
    }
    const sig = r.data;
    this.plotBox.replaceChildren();
    const col = (name: string, scale = 1): number[] => (sig.channels[name] ?? []).map((v) => (v ?? NaN) * scale);
    const t = col("t_s");
    const t0 = t[0] ?? 0;
    const data: uPlot.AlignedData = [
      t.map((v) => v - t0),
      col("reference_rad", DEG),
      col("angle_rad", DEG),
      col("dp_cmd_kgcm2"),
    ];
    this.plot = new uPlot(
      {
        title: `${runId}: angle (°) and Δp (kg/cm²)`,
        width: Math.max(400, this.plotBox.clientWidth - 8),
        height: 170,
        scales: { x: { time: false } },
        axes: [
          { label: "run time (s)" },
          { label: "°" },
          { side: 1, scale: "dp", label: "kg/cm²", grid: { show: false } },
        ],
        series: [
          { label: "t (s)" },
          { label: "reference (°)", stroke: "#999", dash: [4, 4] },
          { label: "angle (°)", stroke: "#d97706", width: 1.5 },
          { label: "Δp (kg/cm²)", stroke: "#1f6feb", scale: "dp" },
        ],
      },
      data,
      this.plotBox,
    );
    this.plot.over.append(this.cursor);
    this.plotBox.dataset.run = runId;
    this.showTime(this.nowS());
  }
}
