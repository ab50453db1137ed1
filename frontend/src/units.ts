// Units of gains and metrics, for labels: every number on the panel carries its unit.

/** Degrees per radian: the panel shows angles in °, the server sends them in rad. */
export const DEG = 180 / Math.PI;

export const GAIN_UNITS: Record<string, string> = {
  Kp: "(kg/cm²)/rad",
  Ki: "(kg/cm²)/(rad·s)",
  Kd: "(kg/cm²)·s/rad",
  Tf: "s",
  Kp_pos: "N·m/rad",
  Ki_pos: "N·m/(rad·s)",
  Kd_pos: "N·m·s/rad",
  Kp_tau: "(kg/cm²)/(N·m)",
  Ki_tau: "(kg/cm²)/(N·m·s)",
  tau_limit: "N·m",
  Tv: "s",
  ff: "(0–1)",
  ratio: "inner ticks per outer",
  feedback: "",
  forget_s: "s",
  adapt_hz: "Hz",
  adapt_spread: "± share of A r²",
  adapt_sensors: "0 encoder, 1 force sensors",
};

/** A metric's unit from its name's suffix (the project names units in names). */
const METRIC_UNITS: Record<string, string> = { iae: "rad·s", ise: "rad²·s", itae: "rad·s²", saturation_fraction: "", amplitude_ratio: "" };

export function metricUnit(name: string): string {
  if (name in METRIC_UNITS) return METRIC_UNITS[name]!;
  if (name.endsWith("_s")) return "s";
  if (name.endsWith("_deg")) return "°";
  if (name.endsWith("_rad")) return "rad";
  if (name.endsWith("_pct") || name.endsWith("_percent")) return "%";
  if (name.endsWith("_kgcm2")) return "kg/cm²";
  if (name.endsWith("_nm")) return "N·m";
  return "";
}
