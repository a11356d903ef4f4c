// Pointer input on the canvas: placing and dragging joints, painting, panning and zooming.

import { record } from "./edits.js";
import { refresh } from "./panel.js";
import { WHEEL_ZOOM, cloneJoints, nextMissing, render, setMessage, state, view } from "./state.js";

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

export function onPointerDown(e) {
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

export function onPointerMove(e) {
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

export function onPointerUp() {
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

export function onWheel(e) {
  if (!state.ex) return;
  e.preventDefault();
  const { sx, sy } = canvasPoint(e);
  view.zoomAt(sx, sy, Math.pow(WHEEL_ZOOM, -e.deltaY));
  refresh();
}
