// The canvas: the image under a zoom and pan, the part masks over it, and the skeleton on top.
// Image coordinates follow gbdb's convention: (0, 0) is the top-left corner of the top-left pixel,
// so a screen point s maps to (s - offset) / scale with no half-pixel shift. Dots and lines are
// drawn in screen space so that they keep their size at any zoom.

export const VIEW = {
  minScale: 0.1,
  maxScale: 40,
  fitMargin: 24, // screen pixels around the image when fitted
  fitMarginTop: 56, // and above it, a band kept free for the suggestion banner
  jointRadius: 6,
  currentRadius: 11,
  hitRadius: 10, // how close a press must be to grab a placed joint
  limbWidth: 3,
  maskAlpha: 0.45,
  selectedMaskAlpha: 0.7,
};

export class View {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.image = null;
    this.scale = 1;
    this.ox = 0;
    this.oy = 0;
    this.dpr = window.devicePixelRatio || 1;
  }

  resize() {
    const rect = this.canvas.getBoundingClientRect();
    this.dpr = window.devicePixelRatio || 1;
    this.canvas.width = Math.max(1, Math.round(rect.width * this.dpr));
    this.canvas.height = Math.max(1, Math.round(rect.height * this.dpr));
    this.cssWidth = rect.width;
    this.cssHeight = rect.height;
  }

  setImage(image) {
    this.image = image;
    this.fit();
  }

  fit() {
    if (!this.image) return;
    const w = this.cssWidth - 2 * VIEW.fitMargin;
    const h = this.cssHeight - VIEW.fitMarginTop - VIEW.fitMargin;
    this.scale = Math.max(VIEW.minScale, Math.min(w / this.image.width, h / this.image.height));
    this.ox = (this.cssWidth - this.scale * this.image.width) / 2;
    this.oy = VIEW.fitMarginTop + (h - this.scale * this.image.height) / 2;
  }

  // Canvas-relative CSS pixels <-> image pixels.
  toImage(sx, sy) {
    return { x: (sx - this.ox) / this.scale, y: (sy - this.oy) / this.scale };
  }

  toScreen(x, y) {
    return { x: this.ox + x * this.scale, y: this.oy + y * this.scale };
  }

  zoomAt(sx, sy, factor) {
    const next = Math.max(VIEW.minScale, Math.min(VIEW.maxScale, this.scale * factor));
    const p = this.toImage(sx, sy);
    this.scale = next;
    this.ox = sx - p.x * next;
    this.oy = sy - p.y * next;
  }

  panBy(dx, dy) {
    this.ox += dx;
    this.oy += dy;
  }

  // scene: {masks, showMasks, selectedPart, skeleton, joints, current, sideOf, colours,
  //         suggestion, brush: {x, y, radius} | null}
  draw(scene) {
    const ctx = this.ctx;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.clearRect(0, 0, this.cssWidth, this.cssHeight);
    if (!this.image) return;
    ctx.save();
    ctx.translate(this.ox, this.oy);
    ctx.scale(this.scale, this.scale);
    // Pixels stay crisp when zoomed in: labels are placed on pixels, not on a blur.
    ctx.imageSmoothingEnabled = this.scale < 1;
    ctx.drawImage(this.image, 0, 0);
    if (scene.masks && scene.showMasks) {
      for (const part of scene.masks.parts) {
        ctx.globalAlpha = part === scene.selectedPart ? VIEW.selectedMaskAlpha : VIEW.maskAlpha;
        ctx.drawImage(scene.masks.layers[part], 0, 0);
      }
      ctx.globalAlpha = 1;
    }
    ctx.restore();
    if (scene.suggestion) this.drawSkeleton(scene, scene.suggestion, { dashed: true });
    this.drawSkeleton(scene, scene.joints, { dashed: false });
    if (scene.brush) this.drawBrush(scene.brush);
  }

  drawSkeleton(scene, joints, { dashed }) {
    const ctx = this.ctx;
    const names = scene.skeleton.joints;
    const at = (name) => {
      const j = joints[names.indexOf(name)];
      return j && j.visibility !== "absent" ? this.toScreen(j.x, j.y) : null;
    };
    ctx.lineCap = "round";
    ctx.setLineDash(dashed ? [7, 5] : []);
    for (const [a, b] of scene.skeleton.edges) {
      const pa = at(a);
      const pb = at(b);
      if (!pa || !pb) continue;
      const side = scene.sideOf[a] === scene.sideOf[b] ? scene.sideOf[a] : "centre";
      ctx.strokeStyle = "rgba(0, 0, 0, 0.6)";
      ctx.lineWidth = VIEW.limbWidth + 2;
      ctx.beginPath();
      ctx.moveTo(pa.x, pa.y);
      ctx.lineTo(pb.x, pb.y);
      ctx.stroke();
      ctx.strokeStyle = scene.colours[side];
      ctx.lineWidth = VIEW.limbWidth;
      ctx.stroke();
    }
    ctx.setLineDash([]);
    names.forEach((name, i) => {
      const j = joints[i];
      if (!j || j.visibility === "absent") return;
      const p = this.toScreen(j.x, j.y);
      const colour = scene.colours[scene.sideOf[name]];
      ctx.beginPath();
      ctx.arc(p.x, p.y, VIEW.jointRadius, 0, 2 * Math.PI);
      ctx.lineWidth = 2;
      ctx.strokeStyle = "#000";
      if (dashed) {
        ctx.setLineDash([3, 3]);
        ctx.strokeStyle = colour;
        ctx.stroke();
        ctx.setLineDash([]);
      } else if (j.visibility === "occluded") {
        // Occluded joints are hollow: the position is a guess behind something.
        ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
        ctx.fill();
        ctx.strokeStyle = colour;
        ctx.lineWidth = 3;
        ctx.stroke();
      } else {
        ctx.fillStyle = colour;
        ctx.fill();
        ctx.stroke();
      }
      if (!dashed && i === scene.current) {
        ctx.beginPath();
        ctx.arc(p.x, p.y, VIEW.currentRadius, 0, 2 * Math.PI);
        ctx.lineWidth = 2.5;
        ctx.strokeStyle = "#fff";
        ctx.stroke();
        ctx.lineWidth = 1;
        ctx.strokeStyle = "#000";
        ctx.beginPath();
        ctx.arc(p.x, p.y, VIEW.currentRadius + 2, 0, 2 * Math.PI);
        ctx.stroke();
        this.drawTag(p, name.replaceAll("_", " "));
      }
    });
  }

  drawTag(p, text) {
    const ctx = this.ctx;
    ctx.font = "600 13px system-ui, sans-serif";
    const w = ctx.measureText(text).width + 10;
    const x = p.x + VIEW.currentRadius + 6;
    const y = p.y - 10;
    ctx.fillStyle = "rgba(20, 24, 31, 0.85)";
    ctx.fillRect(x, y, w, 20);
    ctx.fillStyle = "#fff";
    ctx.fillText(text, x + 5, y + 14);
  }

  drawBrush(brush) {
    const ctx = this.ctx;
    const p = this.toScreen(brush.x, brush.y);
    ctx.beginPath();
    ctx.arc(p.x, p.y, Math.max(1, brush.radius * this.scale), 0, 2 * Math.PI);
    ctx.lineWidth = 1.5;
    ctx.setLineDash(brush.erase ? [4, 3] : []);
    ctx.strokeStyle = "#fff";
    ctx.stroke();
    ctx.setLineDash([]);
  }

  // The placed joint nearest a screen point within the hit radius, or -1.
  hit(joints, sx, sy) {
    let best = -1;
    let bestD = VIEW.hitRadius;
    joints.forEach((j, i) => {
      if (!j || j.visibility === "absent") return;
      const p = this.toScreen(j.x, j.y);
      const d = Math.hypot(p.x - sx, p.y - sy);
      if (d <= bestD) {
        best = i;
        bestD = d;
      }
    });
    return best;
  }
}
