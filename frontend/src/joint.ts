// The rig's joint the panel addresses: a selector in the top bar, shown only for a rig of several
// joints (one joint: the panel looks as it always has). Its choice goes as `?joint=` with every
// request that addresses a joint (state, controller, set-point, experiment) and with the telemetry.
import { api, type Answer, type Schemas } from "./api/client";
import { byId, h } from "./dom";

let selected: string | null = null; // null: the rig's first joint (what the server takes by default)
let names: readonly string[] = []; // the rig's joints, once known
let limits = new Map<string, number>(); // each joint's angle limit as the loop holds it, rad

/** The joint whose samples to stream: the one picked, else a rig's first (a rig of several sends every
 *  joint's columns unless one is asked for); null for the one-joint testbed. */
export function currentJoint(): string | null {
  return selected ?? (names.length > 1 ? (names[0] ?? null) : null);
}

/** The addressed joint's angle limit as the loop holds it (null: not known yet). */
export function jointLimit(): number | null {
  return limits.get(selected ?? names[0] ?? "") ?? null;
}

/** Forget the rig's joints and the one picked (the server has another rig): the next hello says anew. */
export function forgetJoints(): void {
  selected = null;
  names = [];
}

/** The rig's joints as the telemetry's hello names them: true when they change what to stream. */
export function noteJoints(joints: readonly string[]): boolean {
  const before = currentJoint();
  names = joints;
  if (selected !== null && !joints.includes(selected)) selected = null; // another rig now
  return currentJoint() !== before;
}

/** The query that addresses the current joint, for openapi-fetch's `params`. */
export function jointQuery(): { query: { joint?: string } } {
  return { query: selected === null ? {} : { joint: selected } };
}

/** A joint's entry of a state's `joints` (the rig's every joint), the addressed one by default. */
export function jointState(
  st: Answer<Schemas["StatePublic"]>,
  name: string | null = selected,
): Answer<Schemas["JointStatePublic"]> | undefined {
  return name === null ? st.joints[0] : st.joints.find((j) => j.name === name);
}

/** Reads the live rig (GET /api/rig) and offers its joints; `onChange` runs when the operator picks
 *  another. A rig of one joint hides the selector. */
export async function showJoints(onChange: () => void): Promise<void> {
  const r = await api.GET("/api/rig");
  if (!r.data) return;
  const joints = r.data.joints.map((j) => j.name);
  limits = new Map(r.data.joints.map((j) => [j.name, j.angle_limit_rad]));
  const changed = noteJoints(joints);
  const box = byId("joint-box");
  const select = byId<HTMLSelectElement>("joint");
  box.hidden = joints.length < 2;
  select.replaceChildren(...joints.map((n) => h("option", { value: n }, n)));
  select.value = selected ?? joints[0] ?? "";
  select.onchange = () => {
    selected = select.value === joints[0] ? null : select.value;
    onChange();
  };
  if (changed) onChange();
}
