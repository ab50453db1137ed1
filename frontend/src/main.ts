// The operator panel: wires the live plots, the 3D view, the controller, set-point,
// experiments and runs to the API and the telemetry and events WebSockets.
import "./style.css";
import { api, ApiError, type Answer, type Schemas } from "./api/client";
import { connectEvents, connectTelemetry } from "./api/telemetry";
import { CalibrationPanel } from "./calibration";
import { ControllerPanel } from "./controller";
import { byId, fmt, toast } from "./dom";
import { ExperimentPanel } from "./experiment";
import { LivePlots } from "./plots";
import { QueuePanel } from "./queue";
import { ReplayPanel } from "./replay";
import { RunsPanel } from "./runs";
import { SetpointPanel } from "./setpoint";
import { StudiesPanel } from "./studies";
import { currentJoint, forgetJoints, jointLimit, jointQuery, jointState, noteJoints, showJoints } from "./joint";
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
const queue = new QueuePanel(byId("queue"));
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
function showTab(name: string): void {
  for (const t of document.querySelectorAll<HTMLButtonElement>("[role=tab]")) {
    t.setAttribute("aria-selected", String(t.dataset.tab === name));
    byId(`tab-${t.dataset.tab}`).hidden = t.dataset.tab !== name;
  }
  if (name === "runs") void runs.refresh();
  if (name === "studies") void studies.refresh();
  if (name === "calibration") void calibration.refresh();
  if (name === "queue") void queue.refresh();
}
for (const tab of document.querySelectorAll<HTMLButtonElement>("[role=tab]")) {
  tab.addEventListener("click", () => showTab(tab.dataset.tab ?? "live"));
}

// Replays in the 3D view: started from the Runs tab, driven from the 3D tab.
const replay = new ReplayPanel(byId("tab-view3d"), byId("view3d-toolbar"), byId("viewer-box"));
runs.onReplay = (runId) => void replay.start(runId);
replay.onStart = () => showTab("view3d");

// Telemetry.
const conn = byId("conn");
const readout = byId("readout");
const telemetry = () =>
  connectTelemetry({
    rateHz: RATE_HZ,
    maxSamples: PER_FRAME,
    joint: currentJoint,
    onJoints: (joints) => {
      if (noteJoints(joints)) jointChanged(); // a rig of several: stream one joint's, the first by default
    },
    onJointRefused: forgetJoints, // a restarted control process of another rig: ask for its joints afresh
    onFrame: (frame, channels) => store.push(channels, frame.data, frame.lost),
    onState: (state) => {
      conn.dataset.state = state;
      conn.textContent = state === "live" ? "live" : state === "connecting" ? "connecting…" : "reconnecting…";
    },
  });
let stopTelemetry = telemetry();

/** Another joint picked: its samples, controller and state from now on (the plots start afresh). */
function jointChanged(): void {
  stopTelemetry();
  store.clear();
  stopTelemetry = telemetry();
  lastMode = "";
  lastStateT = -Infinity;
  const limit = jointLimit();
  if (limit) setpoint.setLimit(limit);
  void controller.refresh().then(() => controller.analyse()); // the verdict on that joint's model
  void fetchState();
  if (!byId("tab-calibration").hidden) void calibration.refresh();
}
window.setInterval(() => {
  const l = store.latest;
  readout.textContent = `φ ${fmt((l.angle_rad ?? NaN) * DEG, 2, "°")} · ref ${fmt((l.reference_rad ?? NaN) * DEG, 2, "°")} · Δp ${fmt(l.dp_cmd_kgcm2, 3, "kg/cm²")} · τ ${fmt(l.torque_est_nm, 2, "N·m")}`;
}, 200);

// State, health, lease, the experiment and the replay: one snapshot when the events socket
// opens, then the events (the server pushes `state` on a change and `health` every second).
let lastMode = "";
let lastStateT = -Infinity; // an answer older than the newest state shown is dropped
function showState(st: Answer<Schemas["StatePublic"]>): void {
  if (st.t_s < lastStateT) return;
  lastStateT = st.t_s;
  showTrip(st.trip);
  // The sample's fields are its joint's; the addressed joint's controller and reference from the rig's list.
  const joint = jointState(st) ?? st;
  if (st.joint === (currentJoint() ?? st.joints[0]?.name ?? st.joint)) controller.showEstimate(st.estimate);
  setpoint.setTorqueMode(joint.law === "torque");
  setpoint.follow(joint.reference_rad);
  if (joint.mode !== lastMode) {
    lastMode = joint.mode;
    void controller.refresh();
  }
}

function showServerHealth(hl: Answer<Schemas["HealthPublic"]> | null): void {
  showHealth(hl);
  const limit = jointLimit() ?? hl?.angle_limit_rad; // the addressed joint's (a rig's joints have their own)
  if (limit) setpoint.setLimit(limit);
}

async function fetchState(): Promise<void> {
  const r = await api.GET("/api/state", { params: jointQuery() });
  if (r.data) showState(r.data);
  else if (r.response.status === 401) showTokenNeeded();
}

async function fetchHealth(): Promise<void> {
  try {
    const r = await api.GET("/api/health");
    showServerHealth(r.data ?? null);
  } catch {
    showServerHealth(null); // unreachable: the events socket's reconnect brings the next snapshot
  }
}

/** Everything the events keep current, read once (on open: events sent while away are gone). */
async function snapshot(): Promise<void> {
  await Promise.all([fetchHealth(), lease.refresh(), experiment.poll(), replay.refresh(), showJoints(jointChanged)]);
  try {
    await controller.refresh();
    lastMode = "";
    lastStateT = -Infinity; // a restarted control process counts its time from 0 again
    await fetchState();
    void controller.analyse();
  } catch {
    /* the control process is down: health says so; its `control` event brings the next snapshot */
  }
}

function showTokenNeeded(): void {
  conn.dataset.state = "reconnecting";
  conn.textContent = "no token: open the URL softarm printed (…/?token=…)";
}

connectEvents({
  onOpen: () => void snapshot(),
  onClose: (code) => (code === 4401 ? showTokenNeeded() : showServerHealth(null)),
  onEvent: (ev) => {
    if (ev.type === "state") showState(ev as unknown as Answer<Schemas["StatePublic"]>);
    if (ev.type === "trip")
      showTrip({
        cause: String(ev.cause),
        t_s: Number(ev.t_s),
        detail: typeof ev.detail === "string" ? ev.detail : null,
      }); // at once, not at the next state
    if (ev.type === "reset") showTrip(null);
    if (ev.type === "health") showServerHealth(ev as unknown as Answer<Schemas["HealthPublic"]>);
    if (ev.type === "control" && ev.alive) {
      lastStateT = -Infinity; // a (re)started control process: its time starts again
      void snapshot();
    }
    if (ev.type === "gains") void controller.refresh();
    if (ev.type === "lease") void lease.refresh();
    if (ev.type === "replay") replay.apply(ev as unknown as Answer<Schemas["ReplayState"]>);
    if (ev.type === "queue" && !byId("tab-queue").hidden) void queue.refresh();
    if (ev.type === "run_progress" && typeof ev.progress === "number") queue.showProgress(ev.progress);
    if (ev.type === "calibration" && !byId("tab-calibration").hidden) void calibration.refresh();
    if (ev.type.startsWith("run_")) void experiment.poll();
    if (ev.type === "run_saved") {
      // the recorder has written it: the table lists it now, a relay's estimate can be read
      if (typeof ev.run_id === "string") experiment.saved(ev.run_id);
      void runs.refresh();
    }
  },
});
experiment.onStageGains = (mode, gains) => controller.stageGains(mode, gains);
experiment.onQueue = (item, name) => void queue.addExperiment(item, name);
calibration.onInForce = () => void controller.analyse(); // the verdict is judged on the model in force

byId<HTMLIFrameElement>("viewer").src = "/viewer/";

// For the end-to-end tests and curious operators: what the plots drew last.
Object.assign(window, { softarm: { plots, store, replay } });
