// The label page: loads the run's exemplars one at a time, lets the user place joints in template
// order and paint part masks, and saves labels JSON documents back through the server's API.
// The modules: state.js (state and helpers), edits.js (undoable edits), panel.js (side panel
// and status), pointer.js (canvas input), view.js (drawing), masks.js, history.js, rle.js,
// api.js. This one loads and saves, maps keys to actions and wires everything up.

import { ApiError, api } from "./api.js";
import {
  acceptSuggestion,
  cycleVisibility,
  mirror,
  redo,
  refreshDefaults,
  removeCurrent,
  undo,
} from "./edits.js";
import { PartMasks } from "./masks.js";
import { buildSidebar, refresh } from "./panel.js";
import { onPointerDown, onPointerMove, onPointerUp, onWheel } from "./pointer.js";
import { countOnes } from "./rle.js";
import {
  $,
  BRUSH,
  PART_COLOURS,
  labelsDocument,
  percent,
  render,
  setMessage,
  sidesOf,
  state,
  view,
} from "./state.js";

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
    note = `no suggestion: ${err.message}`;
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
