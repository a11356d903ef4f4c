// Part masks of one exemplar: a row-major Uint8Array per part, and an RGBA canvas per part that
// the view draws as a coloured overlay (parts may overlap, so each has its own layer).
//
// A part is in one of three states, which decide what a save sends:
//   "default": computed by the server from the joints and the silhouette; follows the joints;
//   "stored":  edited earlier and saved; kept as it is unless painted or reset;
//   "painted": edited in this page since the exemplar was loaded; sent on save.
// A part that was stored and is now "default" again is sent as null (reset to default).

import { decodeRle, encodeRle } from "./rle.js";

function parseColour(hex) {
  const n = parseInt(hex.slice(1), 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
}

export class PartMasks {
  constructor(parts, width, height, colours) {
    this.parts = parts;
    this.width = width;
    this.height = height;
    this.colours = colours;
    this.data = {};
    this.state = {};
    this.storedEdited = new Set();
    this.layers = {};
    for (const part of parts) {
      this.data[part] = new Uint8Array(width * height);
      this.state[part] = "default";
      const layer = document.createElement("canvas");
      layer.width = width;
      layer.height = height;
      this.layers[part] = layer;
    }
  }

  // Masks as the server sent them with an exemplar; editedParts are the ones stored as edited.
  load(rleByPart, editedParts) {
    this.storedEdited = new Set(editedParts);
    for (const part of this.parts) {
      this.data[part] = rleByPart[part]
        ? decodeRle(rleByPart[part], this.width, this.height)
        : new Uint8Array(this.width * this.height);
      this.state[part] = this.storedEdited.has(part) ? "stored" : "default";
      this.redraw(part);
    }
  }

  // Fresh defaults for the parts that follow the joints; edited parts keep what they have.
  applyDefaults(rleByPart) {
    for (const part of this.parts) {
      if (this.state[part] !== "default") continue;
      this.data[part] = rleByPart[part]
        ? decodeRle(rleByPart[part], this.width, this.height)
        : new Uint8Array(this.width * this.height);
      this.redraw(part);
    }
  }

  // What undo needs to put a part back as it was.
  snapshot(part) {
    return { data: this.data[part].slice(), state: this.state[part] };
  }

  restore(part, snap) {
    this.data[part] = snap.data.slice();
    this.state[part] = snap.state;
    this.redraw(part);
  }

  // Set (value 1) or clear (0) the pixels whose centres lie within radius of the segment a-b.
  paintSegment(part, a, b, radius, value) {
    const w = this.width;
    const h = this.height;
    const mask = this.data[part];
    const x0 = Math.max(0, Math.floor(Math.min(a.x, b.x) - radius));
    const x1 = Math.min(w - 1, Math.ceil(Math.max(a.x, b.x) + radius));
    const y0 = Math.max(0, Math.floor(Math.min(a.y, b.y) - radius));
    const y1 = Math.min(h - 1, Math.ceil(Math.max(a.y, b.y) + radius));
    if (x1 < x0 || y1 < y0) return;
    const dx = b.x - a.x;
    const dy = b.y - a.y;
    const len2 = dx * dx + dy * dy;
    const r2 = radius * radius;
    for (let row = y0; row <= y1; row++) {
      for (let col = x0; col <= x1; col++) {
        const px = col + 0.5;
        const py = row + 0.5;
        let t = len2 > 0 ? ((px - a.x) * dx + (py - a.y) * dy) / len2 : 0;
        t = Math.max(0, Math.min(1, t));
        const ex = px - (a.x + t * dx);
        const ey = py - (a.y + t * dy);
        if (ex * ex + ey * ey <= r2) mask[row * w + col] = value;
      }
    }
    this.state[part] = "painted";
    this.redraw(part, { x0, y0, x1, y1 });
  }

  redraw(part, box) {
    const layer = this.layers[part];
    const ctx = layer.getContext("2d");
    const b = box || { x0: 0, y0: 0, x1: this.width - 1, y1: this.height - 1 };
    const bw = b.x1 - b.x0 + 1;
    const bh = b.y1 - b.y0 + 1;
    const img = ctx.createImageData(bw, bh);
    const [r, g, bl] = parseColour(this.colours[part]);
    const mask = this.data[part];
    for (let row = 0; row < bh; row++) {
      for (let col = 0; col < bw; col++) {
        if (!mask[(row + b.y0) * this.width + col + b.x0]) continue;
        const k = 4 * (row * bw + col);
        img.data[k] = r;
        img.data[k + 1] = g;
        img.data[k + 2] = bl;
        img.data[k + 3] = 255;
      }
    }
    ctx.putImageData(img, b.x0, b.y0);
  }

  // The part_masks of a labels document: painted parts as RLE, parts reset to default as null.
  toLabels() {
    const out = {};
    for (const part of this.parts) {
      if (this.state[part] === "painted") {
        out[part] = encodeRle(this.data[part], this.width, this.height);
      } else if (this.state[part] === "default" && this.storedEdited.has(part)) {
        out[part] = null;
      }
    }
    return out;
  }
}
