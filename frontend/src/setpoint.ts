// Set-point: a slider and a number, in degrees and radians, clamped to the joint's limits;
// in torque mode, a torque reference instead.
import { api, errorText } from "./api/client";
import { jointQuery } from "./joint";
import { fmt, h, toast } from "./dom";
import { DEG } from "./units";

export class SetpointPanel {
  private limitRad = 1.6;
  private torqueMode = false;
  private readonly slider = h("input", {
    type: "range",
    id: "sp-slider",
    min: "-90",
    max: "90",
    step: "0.5",
    value: "0",
    "aria-label": "set-point (°)",
  });
  private readonly deg = h("input", {
    type: "number",
    id: "sp-deg",
    step: "0.5",
    value: "0",
    "aria-label": "set-point (°)",
  });
  private readonly rad = h("input", {
    type: "number",
    id: "sp-rad",
    step: "0.005",
    value: "0",
    "aria-label": "set-point (rad)",
  });
  private readonly torque = h("input", {
    type: "number",
    id: "sp-torque",
    step: "0.1",
    value: "0",
    "aria-label": "torque reference (N·m)",
  });
  private readonly angleRow = h("div", { class: "row" });
  private readonly torqueRow = h("div", { class: "row", hidden: true });
  private readonly note = h("div", { class: "muted", id: "sp-note" });

  constructor(root: HTMLElement) {
    this.slider.addEventListener("input", () => this.show(Number(this.slider.value) / DEG));
    this.slider.addEventListener("change", () => void this.send(Number(this.slider.value) / DEG));
    this.deg.addEventListener("change", () => void this.send(Number(this.deg.value) / DEG));
    this.rad.addEventListener("change", () => void this.send(Number(this.rad.value)));
    this.angleRow.append(this.slider, h("label", {}, this.deg, " °"), h("label", {}, this.rad, " rad"));
    this.torqueRow.append(
      h("label", {}, "torque reference ", this.torque, " N·m"),
      h("button", { id: "sp-torque-send", onclick: () => void this.sendTorque() }, "Send"),
    );
    root.append(h("h2", {}, "Set-point"), this.angleRow, this.torqueRow, this.note);
  }

  setLimit(limitRad: number): void {
    this.limitRad = limitRad;
    const d = Math.floor(limitRad * DEG * 2) / 2;
    this.slider.min = String(-d);
    this.slider.max = String(d);
    this.note.textContent = `within ±${fmt(limitRad, 3, "rad")} (±${fmt(limitRad * DEG, 1, "°")})`;
  }

  setTorqueMode(on: boolean): void {
    this.torqueMode = on;
    this.angleRow.hidden = on;
    this.torqueRow.hidden = !on;
  }

  /** The reference the loop is using, unless the operator is dragging. */
  follow(referenceRad: number): void {
    if (
      document.activeElement === this.slider ||
      document.activeElement === this.deg ||
      document.activeElement === this.rad
    )
      return;
    if (!this.torqueMode) this.show(referenceRad);
  }

  private show(rad: number): void {
    this.slider.value = String(rad * DEG);
    this.deg.value = (rad * DEG).toFixed(1);
    this.rad.value = rad.toFixed(4);
  }

  private async send(rad: number): Promise<void> {
    if (!Number.isFinite(rad)) return toast("set-point: a number is needed", "error");
    const clamped = Math.max(-this.limitRad, Math.min(this.limitRad, rad));
    if (clamped !== rad) toast(`set-point clamped to the joint limit ±${fmt(this.limitRad * DEG, 1, "°")}`);
    this.show(clamped);
    const r = await api.PUT("/api/setpoint", { params: jointQuery(), body: { angle_rad: clamped } });
    if (r.error) toast(`set-point: ${errorText(r.error)}`, "error");
  }

  private async sendTorque(): Promise<void> {
    const r = await api.PUT("/api/setpoint", { params: jointQuery(), body: { torque_nm: Number(this.torque.value) } });
    if (r.error) toast(`torque reference: ${errorText(r.error)}`, "error");
  }
}
