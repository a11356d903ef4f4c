// The label page: loads the run's exemplars one at a time, lets the user place joints in template
// order and paint part masks, and saves labels JSON documents back through the server's API.
// Drawing lives in view.js, masks in masks.js, undo in history.js; this file holds the state
// and turns keys and pointer events into edits.

import { api, ApiError } from "./api.js";
import { History } from "./history.js";
import { PartMasks } from "./masks.js";
import { countOnes } from "./rle.js";
import { View } from "./view.js";

// -- constants ---------------------------------------------------------------------------------
const SIDE_COLOURS = { left: "#3b82f6", right: "#f43f5e", centre: "#facc15" };
// One colour per part, told apart on skin, cloth and background alike.
const PART_COLOURS = [
  "#22c55e", "#3b82f6", "#06b6d4", "#f97316", "#eab308", "#a855f7",
  "#ec4899", "#ef4444", "#84cc16", "#14b8a6", "#6366f1", "#f59e0b",
];
const VISIBILITY_CYCLE = ["visible", "occluded", "absent"];
const BRUSH = { initial: 6, min: 1, max: 120, factor: 1.25 };
const WHEEL_ZOOM = 1.0015; // zoom factor per wheel delta unit
const DEFAULTS_DELAY_MS = 150; // wait for the joints to settle before asking for default masks

// -- state ---------------------------------------------------------------------------------------
const $ = (id) => document.getElementById(id);
const view = new View($("view"));
const state = {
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
let defaultsTimer = null;
let renderQueued = false;

// -- small helpers ------------------------------------------------------------------------------
const cloneJoints = (joints) => joints.map((j) => (j ? { ...j } : null));
const pretty = (name) => name.replaceAll("_", " ");
const percent = (v) => `${Math.round(100 * v)}%`;
const placed = (j) => j && j.visibility !== "absent";

function setMessage(text, kind = "info") {
  state.message = text;
  const el = $("message");
  el.textContent = text;
  el.dataset.kind = kind;
}

function render() {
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

function sidesOf(skeleton) {
  const side = {};
  for (const name of skeleton.joints) side[name] = "centre";
  for (const [a, b] of skeleton.joint_pairs) {
    side[a] = "left";
    side[b] = "right";
  }
  return side;
}

function nextMissing(from) {
  const n = state.joints.length;
  for (let k = 1; k <= n; k++) {
    const i = (from + k) % n;
    if (state.joints[i] === null) return i;
  }
  return -1;
}

// The joints as the labels format lists them: placed and absent ones, not the missing.
function jointLabels() {
  const out = [];
  state.skeleton.joints.forEach((name, i) => {
    const j = state.joints[i];
    if (!j) return;
    if (j.visibility === "absent") out.push({ name, visibility: "absent" });
    else out.push({ name, visibility: j.visibility, x: j.x, y: j.y });
  });
  return out;
}

function labelsDocument(expectedVersion) {
  return {
    format: "gbdb-labels",
    version: 1,
    template: state.ex.template,
    joints: jointLabels(),
    part_masks: state.masks.toLabels(),
    expected_version: expectedVersion,
  };
}

// -- edits and undo -----------------------------------------------------------------------------
function record(step) {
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

function undo() {
  const step = state.history.undo();
  if (!step) return setMessage("nothing to undo");
  applyStep(step, 0);
  setMessage("undone");
  refresh();
}

function redo() {
  const step = state.history.redo();
  if (!step) return setMessage("nothing to redo");
  applyStep(step, 1);
  setMessage("redone");
  refresh();
}

function cycleVisibility() {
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

function removeCurrent() {
  if (!state.joints[state.current]) return;
  editJoints(() => {
    state.joints[state.current] = null;
  });
}

// Swap left and right of the whole skeleton (the template's pairs), and of edited part masks.
function mirror() {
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

function acceptSuggestion() {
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
async function refreshDefaults() {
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

async function resetPart(part) {
  const before = state.masks.snapshot(part);
  if (before.state === "default") return;
  state.masks.state[part] = "default";
  await refreshDefaults();
  record({ masks: [{ part, before, after: state.masks.snapshot(part) }] });
  setMessage(`${pretty(part)}: back to the default from the joints and the silhouette`);
}

function selectPart(part) {
  state.part = part;
  if (state.tool === "joints") state.tool = "brush";
  refresh();
}

// -- loading and saving --------------------------------------------------------------------------
async function loadList() {
  const answer = await api.list();
  state.list = answer.exemplars;
}

function loadImage(url) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error(`cannot load the image ${url}`));
    img.src = url;
  });
}

async function loadExemplar(index) {
  document.body.dataset.loaded = "";
  const id = state.list[index].id;
  const [ex, image] = await Promise.all([api.exemplar(id), loadImage(`/api/exemplars/${id}/image`)]);
  state.index = index;
  state.ex = ex;
  state.skeleton = ex.skeleton;
  state.sideOf = sidesOf(ex.skeleton);
  const byName = Object.fromEntries(ex.joints.map((j) => [j.name, j]));
  state.joints = ex.skeleton.joints.map((name) => {
    const j = byName[name];
    if (!j) return null;
    return { visibility: j.visibility, x: j.x ?? null, y: j.y ?? null };
  });
  const first = state.joints.indexOf(null);
  state.current = first >= 0 ? first : 0;
  const parts = ex.skeleton.parts.map((p) => p.name);
  const colours = Object.fromEntries(parts.map((p, i) => [p, PART_COLOURS[i % PART_COLOURS.length]]));
  state.masks = new PartMasks(parts, ex.width, ex.height, colours);
  state.masks.load(ex.part_masks, ex.edited_parts);
  if (!parts.includes(state.part)) state.part = parts[0] || null;
  state.history.clear();
  state.suggestion = null;
  state.suggestionNote = "";
  state.accepted = null;
  state.drag = null;
  history.replaceState(null, "", `#${id}`);
  buildSidebar();
  view.resize();
  view.setImage(image);
  setMessage(`exemplar ${id}: ${ex.width} x ${ex.height}, template ${ex.template}`);
  refresh();
  document.body.dataset.loaded = String(id);
  if (!state.joints.some((j) => j)) loadSuggestion(ex);
}

async function loadSuggestion(ex) {
  state.suggestionNote = "asking the matcher…";
  refresh();
  let note;
  try {
    const answer = await api.suggestion(ex.id);
    if (ex !== state.ex) return;
    const s = answer.suggestion;
    if (s) {
      state.suggestion = {
        ...s,
        joints: ex.skeleton.joints.map((name) => s.joints[name] || null),
      };
      note =
        `from exemplar ${s.exemplar}${s.mirrored ? " (mirrored)" : ""} · ` +
        `confidence ${percent(s.confidence)} · Enter accepts it`;
    } else {
      note = "no labelled exemplar to suggest joints from";
    }
  } catch (err) {
    if (ex !== state.ex) return;
    note = err.status === 503 ? "suggestions need the matcher (not installed)" : err.message;
  }
  state.suggestionNote = note;
  refresh();
}

async function save(expectedVersion) {
  if (state.busy) return false;
  if (!state.history.dirty && expectedVersion === undefined) {
    setMessage("nothing to save");
    return true;
  }
  state.busy = true;
  document.body.dataset.busy = "1";
  const ex = state.ex;
  try {
    const saved = await api.save(ex.id, labelsDocument(expectedVersion ?? ex.version));
    ex.version = saved.version;
    ex.edited_parts = saved.edited_parts;
    state.masks.storedEdited = new Set(saved.edited_parts);
    for (const part of state.masks.parts) {
      if (state.masks.state[part] === "painted") state.masks.state[part] = "stored";
    }
    state.history.markSaved();
    const entry = state.list[state.index];
    entry.labelled = saved.joints.length > 0;
    entry.version = saved.version;
    setMessage(`saved exemplar ${ex.id} (version ${saved.version})`, "ok");
    return true;
  } catch (err) {
    if (err instanceof ApiError && err.status === 409) {
      showConflict(err);
    } else {
      setMessage(`not saved: ${err.message}`, "error");
    }
    return false;
  } finally {
    state.busy = false;
    document.body.dataset.busy = "";
    refresh();
  }
}

function showConflict(err) {
  const version = err.body.current_version;
  $("conflict-text").textContent =
    `${err.message}. Reload to see their labels (your changes are dropped), or overwrite ` +
    "theirs with yours.";
  const dialog = $("conflict");
  dialog.dataset.version = String(version);
  dialog.showModal();
  setMessage("not saved: someone else saved this exemplar first", "error");
}

async function go(delta) {
  const index = state.index + delta;
  if (state.history.dirty && !(await save())) return; // saved even at the ends of the list
  if (index < 0 || index >= state.list.length) {
    return setMessage(delta > 0 ? "this is the last exemplar" : "this is the first exemplar");
  }
  try {
    await loadExemplar(index);
  } catch (err) {
    setMessage(err.message, "error");
  }
}

// -- the side panel and status line -------------------------------------------------------------
function buildSidebar() {
  const list = $("joints");
  list.replaceChildren();
  state.skeleton.joints.forEach((name, i) => {
    const li = document.createElement("li");
    li.dataset.joint = name;
    const swatch = document.createElement("span");
    swatch.className = "swatch";
    swatch.style.background = SIDE_COLOURS[state.sideOf[name]];
    const label = document.createElement("span");
    label.className = "name";
    label.textContent = pretty(name);
    const vis = document.createElement("span");
    vis.className = "vis";
    li.append(swatch, label, vis);
    li.addEventListener("click", () => {
      state.current = i;
      refresh();
    });
    list.append(li);
  });
  const sides = state.skeleton.true_sides ? ["left", "right"] : ["side a", "side b"];
  $("legend").replaceChildren(
    ...["left", "right"].map((side, k) => {
      const s = document.createElement("span");
      s.className = "key";
      const dot = document.createElement("i");
      dot.style.background = SIDE_COLOURS[side];
      s.append(dot, sides[k]);
      return s;
    }),
  );

  const parts = $("parts");
  parts.replaceChildren();
  for (const part of state.masks.parts) {
    const li = document.createElement("li");
    li.dataset.part = part;
    const swatch = document.createElement("span");
    swatch.className = "swatch square";
    swatch.style.background = state.masks.colours[part];
    const label = document.createElement("span");
    label.className = "name";
    label.textContent = pretty(part);
    const tag = document.createElement("span");
    tag.className = "tag";
    const reset = document.createElement("button");
    reset.type = "button";
    reset.className = "reset";
    reset.textContent = "reset";
    reset.title = "Reset to the default from the joints and the silhouette";
    reset.addEventListener("click", (e) => {
      e.stopPropagation();
      resetPart(part);
    });
    li.append(swatch, label, tag, reset);
    li.addEventListener("click", () => selectPart(part));
    parts.append(li);
  }
}

function refresh() {
  if (!state.ex) return;
  const names = state.skeleton.joints;
  for (const li of $("joints").children) {
    const i = names.indexOf(li.dataset.joint);
    const j = state.joints[i];
    li.classList.toggle("current", i === state.current);
    li.dataset.visibility = j ? j.visibility : "missing";
    li.querySelector(".vis").textContent = j ? j.visibility : "–";
  }
  for (const li of $("parts").children) {
    const part = li.dataset.part;
    const ms = state.masks.state[part];
    li.classList.toggle("selected", part === state.part);
    li.dataset.state = ms;
    li.querySelector(".tag").textContent = ms === "default" ? "default" : "edited";
    li.querySelector(".reset").disabled = ms === "default";
  }
  for (const b of document.querySelectorAll("[data-tool]")) {
    b.classList.toggle("active", b.dataset.tool === state.tool);
    b.setAttribute("aria-pressed", String(b.dataset.tool === state.tool));
  }
  $("brush-size").textContent = String(Math.round(state.brush));
  $("show-masks").checked = state.showMasks;
  // The suggestion is about an empty skeleton: once joints are placed it would only cover the image.
  const anyJoint = state.joints.some((j) => j);
  $("suggestion").hidden = !state.suggestionNote || anyJoint;
  $("suggestion-text").textContent = state.suggestionNote;
  const origin = $("origin");
  origin.hidden = !(state.accepted && anyJoint);
  if (state.accepted) {
    origin.textContent =
      `Suggested from exemplar ${state.accepted.exemplar}, ` +
      `confidence ${percent(state.accepted.confidence)}`;
  }

  const total = state.list.length;
  const labelled = state.list.filter((e) => e.labelled).length;
  $("position").textContent = `Exemplar ${state.index + 1} of ${total} · id ${state.ex.id}`;
  $("progress").textContent = `${labelled} of ${total} labelled`;
  $("dirty").hidden = !state.history.dirty;
  $("prev").disabled = state.index === 0;
  $("next").disabled = state.index === total - 1;
  const placedCount = state.joints.filter(placed).length;
  const tool =
    state.tool === "joints"
      ? `placing ${pretty(names[state.current])}`
      : `${state.tool} on ${pretty(state.part || "-")}`;
  $("hint").textContent =
    `${tool} · ${placedCount} of ${names.length} joints placed · zoom ${percent(view.scale)} · ? for keys`;
  document.title = `${state.history.dirty ? "• " : ""}gbdb label · exemplar ${state.ex.id}`;
  render();
}

// -- pointer ------------------------------------------------------------------------------------
function canvasPoint(e) {
  const rect = view.canvas.getBoundingClientRect();
  return { sx: e.clientX - rect.left, sy: e.clientY - rect.top };
}

function clampToImage(p) {
  return {
    x: Math.min(Math.max(p.x, 0), state.ex.width),
    y: Math.min(Math.max(p.y, 0), state.ex.height),
  };
}

function inImage(p) {
  return p.x >= 0 && p.y >= 0 && p.x <= state.ex.width && p.y <= state.ex.height;
}

const round1 = (v) => Math.round(v * 10) / 10;
const DRAG_START_PX = 3; // a press that moves less than this is a click

function placeCurrent(p) {
  const i = state.current;
  const old = state.joints[i];
  const vis = old && old.visibility === "occluded" ? "occluded" : "visible";
  state.joints[i] = { visibility: vis, x: round1(p.x), y: round1(p.y) };
}

function onPointerDown(e) {
  if (!state.ex) return;
  const { sx, sy } = canvasPoint(e);
  view.canvas.focus();
  if (e.button === 1 || (e.button === 0 && state.spaceDown)) {
    e.preventDefault();
    state.drag = { kind: "pan", sx, sy };
    view.canvas.setPointerCapture(e.pointerId);
    return;
  }
  if (e.button !== 0) return;
  const p = view.toImage(sx, sy);
  if (state.tool === "joints") {
    const hit = view.hit(state.joints, sx, sy);
    const before = cloneJoints(state.joints);
    const currentBefore = state.current;
    const base = { kind: "joint", before, currentBefore, sx, sy, moved: false };
    if (hit >= 0) {
      // A press on a placed joint moves it once the pointer travels; a click without travel
      // places the current joint if it is missing (joints often coincide, like shoulders in a
      // side view), and otherwise selects the joint clicked.
      const placeOnClick = state.joints[state.current] === null;
      if (!placeOnClick) state.current = hit;
      state.drag = { ...base, kind: "press", index: hit, at: p, placeOnClick };
    } else {
      if (!inImage(p)) return setMessage("click inside the image to place a joint");
      placeCurrent(p);
      state.drag = { ...base, index: state.current, moved: true, placed: true };
    }
  } else {
    if (!state.part) return setMessage("choose a part to paint first");
    state.drag = { kind: "paint", part: state.part, before: state.masks.snapshot(state.part), last: p };
    state.masks.paintSegment(state.part, p, p, state.brush, state.tool === "brush" ? 1 : 0);
  }
  view.canvas.setPointerCapture(e.pointerId);
  refresh();
}

function onPointerMove(e) {
  if (!state.ex) return;
  const { sx, sy } = canvasPoint(e);
  const p = view.toImage(sx, sy);
  state.pointer = p;
  const d = state.drag;
  if (d && d.kind === "pan") {
    view.panBy(sx - d.sx, sy - d.sy);
    d.sx = sx;
    d.sy = sy;
  } else if (d && d.kind === "press") {
    if (Math.hypot(sx - d.sx, sy - d.sy) >= DRAG_START_PX) {
      d.kind = "joint";
      state.current = d.index;
      refresh();
    }
  }
  if (d && d.kind === "joint") {
    const q = clampToImage(p);
    const j = state.joints[d.index];
    state.joints[d.index] = { ...j, x: round1(q.x), y: round1(q.y) };
    d.moved = true;
  }
  if (d && d.kind === "paint") {
    state.masks.paintSegment(d.part, d.last, p, state.brush, state.tool === "brush" ? 1 : 0);
    d.last = p;
  }
  render();
}

function onPointerUp() {
  const d = state.drag;
  state.drag = null;
  if (!d) return;
  if (d.kind === "press" && d.placeOnClick) {
    placeCurrent(d.at);
    d.placed = true;
    d.moved = true;
    d.index = state.current;
  }
  if ((d.kind === "joint" || d.kind === "press") && d.moved) {
    if (d.placed) {
      const next = nextMissing(d.index);
      if (next >= 0) state.current = next;
    }
    record({
      joints: [d.before, cloneJoints(state.joints)],
      current: [d.currentBefore, state.current],
    });
  } else if (d.kind === "paint") {
    record({ masks: [{ part: d.part, before: d.before, after: state.masks.snapshot(d.part) }] });
  }
  refresh();
}

function onWheel(e) {
  if (!state.ex) return;
  e.preventDefault();
  const { sx, sy } = canvasPoint(e);
  view.zoomAt(sx, sy, Math.pow(WHEEL_ZOOM, -e.deltaY));
  refresh();
}

// -- keys ---------------------------------------------------------------------------------------
function setTool(tool) {
  state.tool = tool;
  refresh();
}

function resizeBrush(factor) {
  state.brush = Math.min(BRUSH.max, Math.max(BRUSH.min, state.brush * factor));
  if (factor > 1 && state.brush < BRUSH.min + 1) state.brush = BRUSH.min + 1;
  refresh();
}

function toggleHelp() {
  const dialog = $("help");
  if (dialog.open) dialog.close();
  else dialog.showModal();
}

const KEYS = {
  v: cycleVisibility,
  m: mirror,
  z: undo,
  Z: redo,
  n: () => go(1),
  p: () => go(-1),
  s: () => save(),
  "?": toggleHelp,
  Enter: acceptSuggestion,
  j: () => setTool("joints"),
  b: () => setTool("brush"),
  e: () => setTool("eraser"),
  "[": () => resizeBrush(1 / BRUSH.factor),
  "]": () => resizeBrush(BRUSH.factor),
  0: () => {
    view.fit();
    refresh();
  },
  Delete: removeCurrent,
  Backspace: removeCurrent,
};

function onKeyDown(e) {
  if (e.target instanceof HTMLInputElement || !state.ex) return;
  if (document.querySelector("dialog[open]")) {
    if (e.key === "?" && $("help").open) toggleHelp();
    return; // the dialog's own buttons and Escape
  }
  if (e.key === " ") {
    e.preventDefault(); // no page scroll, no click on a focused button
    state.spaceDown = true;
    view.canvas.classList.add("panning");
    return;
  }
  if (e.key === "Tab") {
    e.preventDefault();
    const n = state.joints.length;
    state.current = (state.current + (e.shiftKey ? n - 1 : 1)) % n;
    return refresh();
  }
  if (e.altKey || ((e.ctrlKey || e.metaKey) && !["z", "Z", "s"].includes(e.key))) return;
  const action = KEYS[e.key];
  if (!action) return;
  e.preventDefault();
  if (e.repeat && ["n", "p", "s", "m"].includes(e.key)) return;
  action();
}

function onKeyUp(e) {
  if (e.key === " ") {
    e.preventDefault();
    state.spaceDown = false;
    view.canvas.classList.remove("panning");
  }
}

// -- wiring -------------------------------------------------------------------------------------
function wire() {
  const canvas = view.canvas;
  canvas.addEventListener("pointerdown", onPointerDown);
  canvas.addEventListener("pointermove", onPointerMove);
  canvas.addEventListener("pointerup", onPointerUp);
  canvas.addEventListener("pointercancel", onPointerUp);
  canvas.addEventListener("pointerleave", () => {
    state.pointer = null;
    render();
  });
  canvas.addEventListener("mousedown", (e) => e.button === 1 && e.preventDefault()); // no autoscroll
  canvas.addEventListener("wheel", onWheel, { passive: false });
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  document.addEventListener("keydown", onKeyDown);
  document.addEventListener("keyup", onKeyUp);
  window.addEventListener("blur", () => (state.spaceDown = false));
  new ResizeObserver(() => {
    view.resize();
    render();
  }).observe($("stage"));

  const click = (target, action) =>
    (typeof target === "string" ? $(target) : target).addEventListener("click", () => {
      canvas.focus(); // keys go to the page, not to the button just pressed
      action();
    });
  click("prev", () => go(-1));
  click("next", () => go(1));
  click("save", () => save());
  click("help-button", toggleHelp);
  click("help-close", () => $("help").close());
  for (const b of document.querySelectorAll("[data-tool]")) click(b, () => setTool(b.dataset.tool));
  $("show-masks").addEventListener("change", (e) => {
    state.showMasks = e.target.checked;
    render();
  });
  $("conflict-reload").addEventListener("click", async () => {
    $("conflict").close();
    await loadList();
    await loadExemplar(state.index);
    setMessage("reloaded: these are the labels saved last", "ok");
  });
  $("conflict-overwrite").addEventListener("click", async () => {
    const dialog = $("conflict");
    dialog.close();
    await save(Number(dialog.dataset.version));
  });
  $("conflict-cancel").addEventListener("click", () => $("conflict").close());

  window.addEventListener("beforeunload", (e) => {
    if (state.history.dirty) {
      e.preventDefault();
      e.returnValue = "";
    }
  });
}

// For the browser tests and for curious users at the console: what the page holds right now.
window.gbdbLabel = {
  snapshot() {
    if (!state.ex) return null;
    return {
      id: state.ex.id,
      index: state.index,
      version: state.ex.version,
      dirty: state.history.dirty,
      current: state.skeleton.joints[state.current],
      tool: state.tool,
      part: state.part,
      joints: Object.fromEntries(state.skeleton.joints.map((n, i) => [n, state.joints[i]])),
      maskPixels: Object.fromEntries(state.masks.parts.map((p) => [p, countOnes(state.masks.data[p])])),
      maskStates: { ...state.masks.state },
      suggestion: state.suggestion ? state.suggestion.exemplar : null,
      suggestionNote: state.suggestionNote,
      message: state.message,
      scale: view.scale,
    };
  },
  imageToClient(x, y) {
    const rect = view.canvas.getBoundingClientRect();
    const p = view.toScreen(x, y);
    return { x: rect.left + p.x, y: rect.top + p.y };
  },
  refreshDefaults,
};

async function main() {
  wire();
  try {
    await loadList();
    const wanted = Number(location.hash.slice(1));
    const index = Math.max(0, state.list.findIndex((e) => e.id === wanted));
    await loadExemplar(index);
  } catch (err) {
    setMessage(err.message, "error");
  }
}

main();
