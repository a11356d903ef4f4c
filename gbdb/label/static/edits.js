// Edits of joints and part masks, each recorded as one undoable step.

import { api } from "./api.js";
import { refresh } from "./panel.js";
import {
  DEFAULTS_DELAY_MS,
  VISIBILITY_CYCLE,
  cloneJoints,
  jointLabels,
  nextMissing,
  percent,
  pretty,
  setMessage,
  state,
} from "./state.js";

let defaultsTimer = null;

// -- edits and undo -----------------------------------------------------------------------------
export function record(step) {
  state.history.push(step);
  if (step.joints) scheduleDefaults();
  refresh();
}

function editJoints(change) {
  const before = cloneJoints(state.joints);
  const currentBefore = state.current;
  change();
  record({ joints: [before, cloneJoints(state.joints)], current: [currentBefore, state.current] });
}

function applyStep(step, side) {
  if (step.joints) state.joints = cloneJoints(step.joints[side]);
  for (const m of step.masks || []) state.masks.restore(m.part, side ? m.after : m.before);
  if (step.current) state.current = step.current[side];
  if (step.joints) scheduleDefaults();
}

export function undo() {
  const step = state.history.undo();
  if (!step) return setMessage("nothing to undo");
  applyStep(step, 0);
  setMessage("undone");
  refresh();
}

export function redo() {
  const step = state.history.redo();
  if (!step) return setMessage("nothing to redo");
  applyStep(step, 1);
  setMessage("redone");
  refresh();
}

export function cycleVisibility() {
  const i = state.current;
  editJoints(() => {
    const j = state.joints[i];
    if (!j) {
      // Not placed yet: the joint is not in the picture at all; move on to the next one.
      state.joints[i] = { visibility: "absent", x: null, y: null };
      const next = nextMissing(i);
      if (next >= 0) state.current = next;
      return;
    }
    const k = VISIBILITY_CYCLE.indexOf(j.visibility);
    let vis = VISIBILITY_CYCLE[(k + 1) % VISIBILITY_CYCLE.length];
    if (vis === "visible" && j.x === null) vis = null; // absent and never placed: missing again
    state.joints[i] = vis ? { ...j, visibility: vis } : null;
  });
  const j = state.joints[i];
  setMessage(`${pretty(state.skeleton.joints[i])}: ${j ? j.visibility : "not placed"}`);
}

export function removeCurrent() {
  if (!state.joints[state.current]) return;
  editJoints(() => {
    state.joints[state.current] = null;
  });
}

// Swap left and right of the whole skeleton (the template's pairs), and of edited part masks.
export function mirror() {
  const names = state.skeleton.joints;
  const maskSteps = [];
  const before = cloneJoints(state.joints);
  for (const [a, b] of state.skeleton.joint_pairs) {
    const ia = names.indexOf(a);
    const ib = names.indexOf(b);
    [state.joints[ia], state.joints[ib]] = [state.joints[ib], state.joints[ia]];
  }
  for (const [a, b] of state.skeleton.part_pairs) {
    const sa = state.masks.snapshot(a);
    const sb = state.masks.snapshot(b);
    if (sa.state === "default" && sb.state === "default") continue; // defaults follow the joints
    // A mask moved to the other side no longer equals what is stored under its new name.
    const moved = (s) => ({ data: s.data, state: s.state === "stored" ? "painted" : s.state });
    state.masks.restore(a, moved(sb));
    state.masks.restore(b, moved(sa));
    maskSteps.push({ part: a, before: sa, after: state.masks.snapshot(a) });
    maskSteps.push({ part: b, before: sb, after: state.masks.snapshot(b) });
  }
  record({
    joints: [before, cloneJoints(state.joints)],
    masks: maskSteps,
    current: [state.current, state.current],
  });
  setMessage("mirrored: left and right swapped");
}

export function acceptSuggestion() {
  const s = state.suggestion;
  if (!s) return setMessage(state.suggestionNote || "no suggestion for this exemplar");
  if (state.joints.some((j) => j)) return setMessage("joints are already placed");
  state.accepted = { exemplar: s.exemplar, confidence: s.confidence };
  editJoints(() => {
    state.joints = s.joints.map((j) => (j ? { visibility: "visible", x: j.x, y: j.y } : null));
    const first = state.joints.indexOf(null);
    state.current = first >= 0 ? first : 0;
  });
  setMessage(
    `accepted the suggestion from exemplar ${s.exemplar} (confidence ${percent(s.confidence)}): ` +
      "drag joints to correct them",
    "ok",
  );
}

// -- part masks ----------------------------------------------------------------------------------
function scheduleDefaults() {
  clearTimeout(defaultsTimer);
  defaultsTimer = setTimeout(refreshDefaults, DEFAULTS_DELAY_MS);
}

// Ask the server for the masks the current (unsaved) joints imply; parts the user edited keep
// theirs. Answers to older questions are dropped.
export async function refreshDefaults() {
  clearTimeout(defaultsTimer);
  const seq = ++state.defaultsSeq;
  const ex = state.ex;
  try {
    const answer = await api.defaultMasks(ex.id, jointLabels());
    if (seq !== state.defaultsSeq || ex !== state.ex) return;
    state.masks.applyDefaults(answer.part_masks);
    refresh();
  } catch (err) {
    if (ex === state.ex) setMessage(err.message, "error");
  }
}

export async function resetPart(part) {
  const before = state.masks.snapshot(part);
  if (before.state === "default") return;
  state.masks.state[part] = "default";
  await refreshDefaults();
  record({ masks: [{ part, before, after: state.masks.snapshot(part) }] });
  setMessage(`${pretty(part)}: back to the default from the joints and the silhouette`);
}

export function selectPart(part) {
  state.part = part;
  if (state.tool === "joints") state.tool = "brush";
  refresh();
}
