// What the page holds: the constants, the one state object, the view, and the small helpers
// every other module of the page shares.

import { History } from "./history.js";
import { View } from "./view.js";

// -- constants ---------------------------------------------------------------------------------
export const SIDE_COLOURS = { left: "#3b82f6", right: "#f43f5e", centre: "#facc15" };
// One colour per part, told apart on skin, cloth and background alike.
export const PART_COLOURS = [
  "#22c55e", "#3b82f6", "#06b6d4", "#f97316", "#eab308", "#a855f7",
  "#ec4899", "#ef4444", "#84cc16", "#14b8a6", "#6366f1", "#f59e0b",
];
export const VISIBILITY_CYCLE = ["visible", "occluded", "absent"];
export const BRUSH = { initial: 6, min: 1, max: 120, factor: 1.25 };
export const WHEEL_ZOOM = 1.0015; // zoom factor per wheel delta unit
export const DEFAULTS_DELAY_MS = 150; // wait for the joints to settle before asking for default masks

// -- state ---------------------------------------------------------------------------------------
export const $ = (id) => document.getElementById(id);
export const view = new View($("view"));
export const state = {
  list: [], // [{id, labelled, ...}] in page order
  index: 0,
  ex: null, // the exemplar as the server sent it (version kept current after saves)
  skeleton: null,
  joints: [], // template order; null = not placed yet, else {visibility, x, y}
  current: 0,
  masks: null,
  part: null,
  history: new History(),
  tool: "joints",
  brush: BRUSH.initial,
  showMasks: true,
  sideOf: {},
  suggestion: null, // {exemplar, confidence, cost, joints: [...template order]} or null
  suggestionNote: "",
  accepted: null, // the suggestion the joints started from: {exemplar, confidence}
  spaceDown: false,
  drag: null,
  pointer: null,
  busy: false,
  defaultsSeq: 0,
  message: "",
};
let renderQueued = false;

// -- small helpers ------------------------------------------------------------------------------
export const cloneJoints = (joints) => joints.map((j) => (j ? { ...j } : null));
export const pretty = (name) => name.replaceAll("_", " ");
export const percent = (v) => `${Math.round(100 * v)}%`;
export const placed = (j) => j && j.visibility !== "absent";

export function setMessage(text, kind = "info") {
  state.message = text;
  const el = $("message");
  el.textContent = text;
  el.dataset.kind = kind;
}

export function render() {
  if (renderQueued) return;
  renderQueued = true;
  requestAnimationFrame(() => {
    renderQueued = false;
    draw();
  });
}

function draw() {
  if (!state.ex) return;
  const showSuggestion = state.suggestion && !state.joints.some((j) => j);
  view.draw({
    masks: state.masks,
    showMasks: state.showMasks,
    selectedPart: state.tool === "joints" ? null : state.part,
    skeleton: state.skeleton,
    joints: state.joints,
    current: state.current,
    sideOf: state.sideOf,
    colours: SIDE_COLOURS,
    suggestion: showSuggestion ? state.suggestion.joints : null,
    brush:
      state.tool !== "joints" && state.pointer
        ? { ...state.pointer, radius: state.brush, erase: state.tool === "eraser" }
        : null,
  });
}

export function sidesOf(skeleton) {
  const side = {};
  for (const name of skeleton.joints) side[name] = "centre";
  for (const [a, b] of skeleton.joint_pairs) {
    side[a] = "left";
    side[b] = "right";
  }
  return side;
}

export function nextMissing(from) {
  const n = state.joints.length;
  for (let k = 1; k <= n; k++) {
    const i = (from + k) % n;
    if (state.joints[i] === null) return i;
  }
  return -1;
}

// The joints as the labels format lists them: placed and absent ones, not the missing.
export function jointLabels() {
  const out = [];
  state.skeleton.joints.forEach((name, i) => {
    const j = state.joints[i];
    if (!j) return;
    if (j.visibility === "absent") out.push({ name, visibility: "absent" });
    else out.push({ name, visibility: j.visibility, x: j.x, y: j.y });
  });
  return out;
}

export function labelsDocument(expectedVersion) {
  return {
    format: "gbdb-labels",
    version: 1,
    template: state.ex.template,
    joints: jointLabels(),
    part_masks: state.masks.toLabels(),
    expected_version: expectedVersion,
  };
}
