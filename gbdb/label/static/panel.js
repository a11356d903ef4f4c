// The side panel (joints, tools, parts) and the status line, redrawn from the state.

import { resetPart, selectPart } from "./edits.js";
import { $, SIDE_COLOURS, percent, placed, pretty, render, state, view } from "./state.js";

export function buildSidebar() {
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

export function refresh() {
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
