// Always visible: e-stop (button and Esc), the trip banner with Reset, the controller's
// health, the control lease (who holds it; take, release) and the connection state.
import { api, currentLeaseId, errorText, setLeaseId, type Schemas } from "./api/client";
import { byId, fmt, h, toast } from "./dom";

const HOLDER_KEY = "softarm.holder";

export function holderName(): string {
  let name = sessionStorage.getItem(HOLDER_KEY);
  if (!name) {
    name = `panel-${Math.random().toString(36).slice(2, 6)}`;
    sessionStorage.setItem(HOLDER_KEY, name);
  }
  return name;
}

export async function estop(): Promise<void> {
  const r = await api.POST("/api/estop", {});
  if (r.error) toast(`e-stop: ${errorText(r.error)}`, "error");
}

async function tripReset(): Promise<void> {
  const r = await api.POST("/api/reset", {});
  if (r.error)
    toast(`reset: ${errorText(r.error)}${r.response.status === 403 ? " (take the lease first)" : ""}`, "error");
}

export function installEstop(): void {
  byId("estop").addEventListener("click", () => void estop());
  window.addEventListener("keydown", (ev) => {
    if (ev.key === "Escape") {
      ev.preventDefault();
      void estop();
    }
  });
  byId("trip-reset").addEventListener("click", () => void tripReset());
}

export function showTrip(trip: Schemas["Trip"] | null | undefined): void {
  const banner = byId("trip");
  banner.hidden = !trip;
  document.body.classList.toggle("tripped", Boolean(trip));
  if (trip)
    byId("trip-text").textContent =
      `TRIPPED: ${trip.cause} at t = ${fmt(trip.t_s, 3, "s")}${trip.detail ? `: ${trip.detail}` : ""} — the joint is ` +
      "in the safe state (Δp ramped to 0). Reset clears the latch.";
}

/** What the loop's figures cover: steady state once the start-up's first ticks are past (their
 * worst is kept apart, so a maximum here is steady state's). */
function steadiness(t: Record<string, number>): string {
  if (!t.steady) return "; start-up (the first 2 s of ticks)";
  return (
    `; steady state — start-up's worst: lateness ${micros(t.startup_lateness_max_us)}, ` +
    `tick ${micros(t.startup_compute_max_us)}, ${fmt(t.startup_overruns, 0)} overruns`
  );
}

export function showHealth(hl: Schemas["HealthPublic"] | null): void {
  const el = byId("health");
  if (!hl) {
    el.textContent = "server unreachable";
    el.dataset.status = "down";
    return;
  }
  const t = hl.timing ?? {};
  el.dataset.status = hl.status;
  el.replaceChildren(
    h("span", { title: "loop rate (median period)" }, `loop ${fmt(t.rate_hz, 0, "Hz")}`),
    h(
      "span",
      { title: `wake-up lateness p99 (max ${micros(t.lateness_max_us)})${steadiness(t)}` },
      `late p99 ${micros(t.lateness_p99_us)}`,
    ),
    h(
      "span",
      { title: `the tick's own work, p99.9 (max ${micros(t.compute_max_us)})${steadiness(t)}` },
      `tick p99.9 ${micros(t.compute_p999_us)}`,
    ),
    h("span", { title: `ticks that overran their period${steadiness(t)}` }, `overruns ${fmt(t.overruns, 0)}`),
    h(
      "span",
      { title: "heartbeat age" },
      `heartbeat ${fmt(hl.heartbeat_age_s === null || hl.heartbeat_age_s === undefined ? null : hl.heartbeat_age_s * 1e3, 0, "ms")}`,
    ),
    h("span", { class: "muted" }, `${hl.driver ?? "no control process"}${hl.simulated ? " (sim)" : ""}`),
  );
}

/** A duration given in µs, shown in ms from 10 ms up. */
function micros(us: number | undefined): string {
  return us !== undefined && us >= 10_000 ? fmt(us / 1e3, 1, "ms") : fmt(us, 0, "µs");
}

/** Renew a held lease this long before it would lapse. */
const RENEW_BEFORE_S = 10;

/** The lease box follows `lease` events (take, release, takeover, lapse) and renews its own lease
 * on a timer of its own (a keep-alive, not a poll). */
export class LeaseBox {
  private status: Schemas["LeaseStatus"] | null = null;
  private readonly el = byId("lease");
  private renewTimer: number | undefined;

  get mine(): boolean {
    return Boolean(this.status?.held && this.status.holder === holderName() && currentLeaseId());
  }

  async refresh(): Promise<void> {
    const r = await api.GET("/api/lease");
    if (!r.data) return;
    this.status = r.data;
    if (this.mine && (r.data.expires_s ?? 0) < RENEW_BEFORE_S + 2)
      await this.take(false, true); // renew before it lapses
    else if (this.mine)
      this.renewIn(r.data.expires_s ?? 0); // a reloaded page keeps renewing its lease
    else if (!r.data.held && currentLeaseId())
      await this.take(false, true); // a restarted server forgot it: nobody else has it
    else if (r.data.holder !== holderName() && currentLeaseId()) setLeaseId(null); // taken over
    this.render();
  }

  private render(): void {
    const s = this.status;
    const text = !s?.held ? "lease: free" : this.mine ? `lease: you (${holderName()})` : `lease: ${s.holder}`;
    this.el.replaceChildren(
      h("span", { id: "lease-holder", "data-mine": String(this.mine) }, text),
      this.mine
        ? h("button", { id: "lease-release", onclick: () => void this.release() }, "Release")
        : h(
            "button",
            { id: "lease-take", class: "primary", onclick: () => void this.take(Boolean(s?.held)) },
            "Take control",
          ),
    );
  }

  async take(force: boolean, quiet = false): Promise<void> {
    if (force && !quiet && !window.confirm(`${this.status?.holder} holds the lease. Take it over?`)) return;
    let r;
    try {
      r = await api.POST("/api/lease", { body: { holder: holderName(), force } });
    } catch {
      if (quiet && this.mine) this.retryRenewal(); // the server is restarting: try again soon
      return;
    }
    if (r.error || !r.data) {
      toast(`lease: ${errorText(r.error)}`, "error");
      return;
    }
    setLeaseId(r.data.lease_id);
    this.status = { held: true, holder: r.data.holder, expires_s: r.data.expires_s };
    this.render();
    this.renewIn(r.data.expires_s);
  }

  /** Renew a lease of `expiresS` left before it lapses. */
  private renewIn(expiresS: number): void {
    window.clearTimeout(this.renewTimer);
    const inMs = Math.max(expiresS / 2, expiresS - RENEW_BEFORE_S) * 1000;
    this.renewTimer = window.setTimeout(() => void (this.mine ? this.take(false, true) : undefined), inMs);
  }

  private retryRenewal(): void {
    window.clearTimeout(this.renewTimer);
    this.renewTimer = window.setTimeout(() => void (this.mine ? this.take(false, true) : undefined), 2000);
  }

  private async release(): Promise<void> {
    window.clearTimeout(this.renewTimer);
    await api.DELETE("/api/lease", {});
    setLeaseId(null);
    await this.refresh();
  }
}
