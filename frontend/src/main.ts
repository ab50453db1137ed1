// The operator panel: wires the live plots, the 3D view, the controller, set-point,
// experiments and runs to the API and the telemetry and events WebSockets.
import "./style.css";
import { api, ApiError } from "./api/client";
import { connectEvents, connectTelemetry } from "./api/telemetry";
import { CalibrationPanel } from "./calibration";
import { ControllerPanel } from "./controller";
import { byId, fmt, toast } from "./dom";
import { ExperimentPanel } from "./experiment";
import { LivePlots } from "./plots";
import { RunsPanel } from "./runs";
import { SetpointPanel } from "./setpoint";
import { StudiesPanel } from "./studies";
import { installEstop, LeaseBox, showHealth, showTrip } from "./status";
import { SampleStore } from "./store";
import { DEG } from "./units";

// A request that fails because the server is unreachable (fetch's TypeError) is expected
// while it restarts: the connection state says so and the next poll retries. A refusal by
// the server is shown. Anything else is a bug and reaches the console.
window.addEventListener("unhandledrejection", (ev) => {
  if (ev.reason instanceof TypeError && /fetch/i.test(ev.reason.message)) ev.preventDefault();
  else if (ev.reason instanceof ApiError) {
    ev.preventDefault();
    if (ev.reason.status !== 503) toast(ev.reason.message, "error");
  }
});

const RATE_HZ = 50;
const PER_FRAME = 24; // min/max-decimated samples per channel per frame: 1200 per second

const store = new SampleStore(65536);
const plots = new LivePlots(byId("plots"), store);
const controller = new ControllerPanel(byId("controller"));
const setpoint = new SetpointPanel(byId("setpoint"));
const experiment = new ExperimentPanel(byId("experiment"));
const runs = new RunsPanel(byId("runs"));
const studies = new StudiesPanel(byId("studies"));
const calibration = new CalibrationPanel(byId("calibration"));
// The controllers each panel offers are the server's presets (where each is offered: a fact of the server).
controller.onPresets = (presets) => {
  experiment.setPresets(presets);
  studies.setPresets(presets);
};
const lease = new LeaseBox();
installEstop();

// Live plots: window, pause.
const pauseBtn = byId<HTMLButtonElement>("pause");
pauseBtn.addEventListener("click", () => plots.setPaused(!plots.paused));
plots.onPauseChange = (p) => {
  pauseBtn.textContent = p ? "Resume" : "Pause";
  pauseBtn.setAttribute("aria-pressed", String(p));
};
byId<HTMLSelectElement>("window").addEventListener("change", (ev) => {
  plots.windowS = Number((ev.target as HTMLSelectElement).value);
  plots.draw();
});

// Tabs of the left column.
for (const tab of document.querySelectorAll<HTMLButtonElement>("[role=tab]")) {
  tab.addEventListener("click", () => {
    for (const t of document.querySelectorAll<HTMLButtonElement>("[role=tab]")) {
      t.setAttribute("aria-selected", String(t === tab));
      byId(`tab-${t.dataset.tab}`).hidden = t !== tab;
    }
    if (tab.dataset.tab === "runs") void runs.refresh();
    if (tab.dataset.tab === "studies") void studies.refresh();
    if (tab.dataset.tab === "calibration") void calibration.refresh();
  });
}

// Telemetry.
const conn = byId("conn");
const readout = byId("readout");
connectTelemetry({
  rateHz: RATE_HZ,
  maxSamples: PER_FRAME,
  onFrame: (frame, channels) => store.push(channels, frame.data, frame.lost),
  onState: (state) => {
    conn.dataset.state = state;
    conn.textContent = state === "live" ? "live" : state === "connecting" ? "connecting…" : "reconnecting…";
  },
});
window.setInterval(() => {
  const l = store.latest;
  readout.textContent = `φ ${fmt((l.angle_rad ?? NaN) * DEG, 2, "°")} · ref ${fmt((l.reference_rad ?? NaN) * DEG, 2, "°")} · Δp ${fmt(l.dp_cmd_kgcm2, 3, "kg/cm²")} · τ ${fmt(l.torque_est_nm, 2, "N·m")}`;
}, 200);

// State, health, lease: polled; events make the changes immediate.
let lastMode = "";
async function pollState(): Promise<void> {
  const r = await api.GET("/api/state");
  if (!r.data) {
    if (r.response.status === 401) showTokenNeeded();
    return;
  }
  showTrip(r.data.trip);
  controller.showEstimate(r.data.estimate);
  setpoint.setTorqueMode(r.data.law === "torque");
  setpoint.follow(r.data.reference_rad);
  if (r.data.mode !== lastMode) {
    lastMode = r.data.mode;
    await controller.refresh();
  }
}

async function pollHealth(): Promise<void> {
  try {
    const r = await api.GET("/api/health");
    showHealth(r.data ?? null);
    if (r.data?.angle_limit_rad) setpoint.setLimit(r.data.angle_limit_rad);
  } catch {
    showHealth(null);
  }
}

function showTokenNeeded(): void {
  conn.dataset.state = "reconnecting";
  conn.textContent = "no token: open the URL softarm printed (…/?token=…)";
}

connectEvents((ev) => {
  if (["trip", "reset", "estop", "mode", "control"].includes(ev.type)) void pollState();
  if (ev.type === "gains") void controller.refresh();
  if (ev.type === "lease") void lease.refresh();
  if (ev.type === "calibration" && !byId("tab-calibration").hidden) void calibration.refresh();
  if (ev.type.startsWith("run_")) void experiment.poll();
  if (ev.type === "run_saved") void runs.refresh(); // the recorder has written it: the table lists it now
});
experiment.onStageGains = (mode, gains) => controller.stageGains(mode, gains);
calibration.onInForce = () => void controller.analyse(); // the verdict is judged on the model in force

byId<HTMLIFrameElement>("viewer").src = "/viewer/";

async function start(): Promise<void> {
  await Promise.all([pollHealth(), lease.refresh()]);
  try {
    await controller.refresh();
    void controller.analyse();
  } catch {
    /* the control process is down: health says so; the next poll retries */
  }
  await pollState();
  window.setInterval(() => void pollState(), 500);
  window.setInterval(() => void pollHealth(), 1000);
  window.setInterval(() => void lease.refresh(), 2000);
  window.setInterval(() => void experiment.poll(), 1000);
}
void start();

// For the end-to-end tests and curious operators: what the plots drew last.
Object.assign(window, { softarm: { plots, store } });
