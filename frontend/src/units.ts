// The panel's display unit for angles: the server sends every angle in rad; the operator reads °.
// Every other unit is the server's (its schema's x-unit, a preset's units: api/facts.ts).

/** Degrees per radian: the panel shows angles in °, the server sends them in rad. */
export const DEG = 180 / Math.PI;
