// The telemetry WebSocket: binary frames (layout generated from the server, telemetry.gen.ts)
// decoded into channel arrays, with automatic reconnect.
import {
  CHANNELS,
  FLAG_DECIMATED,
  FRAME_HEADER_BYTES,
  FRAME_MAGIC,
  FRAME_OFFSETS,
  FRAME_VERSION,
  NO_TIME_CHANNEL,
} from "./telemetry.gen";

export interface Frame {
  seq: number;
  firstIndex: number;
  lost: number;
  decimated: boolean;
  n: number;
  /** One array per channel, in the hello message's order; the time channel exact (float64). */
  data: (Float32Array | Float64Array)[];
}

export function decodeFrame(buf: ArrayBuffer): Frame {
  const view = new DataView(buf);
  const magic = String.fromCharCode(...new Uint8Array(buf, 0, 4));
  if (magic !== FRAME_MAGIC || view.getUint16(FRAME_OFFSETS.version, true) !== FRAME_VERSION) {
    throw new Error("not a softarm telemetry frame of this version");
  }
  const nCh = view.getUint16(FRAME_OFFSETS.n_channels, true);
  const n = view.getUint32(FRAME_OFFSETS.n_samples, true);
  const tChannel = view.getUint16(FRAME_OFFSETS.t_channel, true);
  const t0 = view.getFloat64(FRAME_OFFSETS.t0_s, true);
  const data: (Float32Array | Float64Array)[] = [];
  for (let c = 0; c < nCh; c++) {
    const values = new Float32Array(buf, FRAME_HEADER_BYTES + c * n * 4, n);
    // Time comes as a float64 start and float32 offsets: float32 times alone jitter the 0.5 ms
    // period after an hour of uptime and repeat after two.
    data.push(c === tChannel && tChannel !== NO_TIME_CHANNEL ? Float64Array.from(values, (dt) => t0 + dt) : values);
  }
  return {
    seq: Number(view.getBigUint64(FRAME_OFFSETS.frame_seq, true)),
    firstIndex: Number(view.getBigUint64(FRAME_OFFSETS.first_index, true)),
    lost: view.getUint32(FRAME_OFFSETS.lost, true),
    decimated: (view.getUint16(FRAME_OFFSETS.flags, true) & FLAG_DECIMATED) !== 0,
    n,
    data,
  };
}

export type ConnState = "connecting" | "live" | "reconnecting";

export interface TelemetryOptions {
  rateHz: number;
  maxSamples: number;
  onFrame: (frame: Frame, channels: readonly string[]) => void;
  onState: (state: ConnState) => void;
  /** The rig's joint whose channels to stream (null: as the server sends them), read at each (re)connect. */
  joint?: () => string | null;
  /** The rig's joints, as the hello names them (a rig of several: which to stream may change). */
  onJoints?: (joints: readonly string[]) => void;
  /** The server refused the joint asked for (4422: another rig now); the next connect asks again. */
  onJointRefused?: () => void;
}

/** Connects, and reconnects with backoff (0.5 s doubling to 5 s) whenever the socket closes. */
export function connectTelemetry(opts: TelemetryOptions): () => void {
  let ws: WebSocket | null = null;
  let channels: readonly string[] = CHANNELS;
  let backoff = 500;
  let stopped = false;
  const open = () => {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    ws = new WebSocket(
      `${proto}://${location.host}/ws/telemetry?rate_hz=${opts.rateHz}&format=binary&max_samples=${opts.maxSamples}` +
        jointParam(opts.joint?.() ?? null),
    );
    ws.binaryType = "arraybuffer";
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") {
        const hello = JSON.parse(ev.data) as { type: string; channels?: string[]; joints?: string[] };
        if (hello.type === "hello" && hello.channels) channels = hello.channels;
        if (hello.type === "hello" && hello.joints) opts.onJoints?.(hello.joints);
        backoff = 500;
        opts.onState("live");
        return;
      }
      opts.onFrame(decodeFrame(ev.data as ArrayBuffer), channels);
    };
    ws.onclose = (ev) => {
      if (stopped) return;
      if (ev.code === 4422) opts.onJointRefused?.();
      opts.onState("reconnecting");
      setTimeout(open, backoff);
      backoff = Math.min(5000, backoff * 2);
    };
  };
  opts.onState("connecting");
  open();
  return () => {
    stopped = true;
    ws?.close();
  };
}

/** One message of the events WebSocket: every one names its type. */
type ServerEvent = Record<string, unknown> & { type: string };

export interface EventsOptions {
  /** The socket opened: take a snapshot of what the events keep current (missed ones are gone). */
  onOpen: () => void;
  /** It closed (4401: no valid token); it reconnects by itself. */
  onClose: (code: number) => void;
  onEvent: (ev: ServerEvent) => void;
}

/** The server sends `health` every second: a socket silent this long is dead (a half-open
 * connection never closes by itself), so it is closed and opened again. */
const SILENT_MS = 3500;

/** The events WebSocket (docs/telemetry.md lists them), reconnecting like telemetry. */
export function connectEvents(opts: EventsOptions): void {
  let backoff = 500;
  const open = () => {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}/ws/events`);
    let watchdog: number | undefined;
    const listen = () => {
      window.clearTimeout(watchdog);
      watchdog = window.setTimeout(() => ws.close(), SILENT_MS);
    };
    ws.onopen = () => {
      backoff = 500;
      listen();
      opts.onOpen();
    };
    ws.onmessage = (ev) => {
      listen();
      opts.onEvent(JSON.parse(ev.data as string) as ServerEvent);
    };
    ws.onclose = (ev) => {
      window.clearTimeout(watchdog);
      opts.onClose(ev.code);
      setTimeout(open, backoff);
      backoff = Math.min(5000, backoff * 2);
    };
  };
  open();
}

function jointParam(joint: string | null): string {
  return joint === null ? "" : `&joint=${encodeURIComponent(joint)}`;
}
