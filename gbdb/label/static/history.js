// Undo and redo. Each step records the joints before and after and, for mask edits, the masks
// of the parts it touched, so that undo restores exactly what the user saw. The saved position
// tells whether the current state differs from what is in the database.

// Mask steps keep two copies of a part's mask: on a large image that is megabytes a stroke, so
// the oldest steps are dropped past a memory budget as well as past a count.
const LIMITS = { steps: 200, bytes: 256 * 1024 * 1024 };

function stepBytes(step) {
  let n = 0;
  for (const m of step.masks || []) n += m.before.data.length + m.after.data.length;
  return n;
}

export class History {
  constructor(limits = LIMITS) {
    this.limits = limits;
    this.clear();
  }

  clear() {
    this.done = [];
    this.undone = [];
    this.savedAt = 0;
  }

  get bytes() {
    let n = 0;
    for (const step of this.done.concat(this.undone)) n += stepBytes(step);
    return n;
  }

  // step: {joints: [before, after] | undefined, masks: [{part, before, after}] | undefined,
  //        current: [before, after]}
  push(step) {
    if (this.done.length < this.savedAt) this.savedAt = -1; // the saved state is gone for good
    this.done.push(step);
    this.undone = [];
    while (
      this.done.length > 1 &&
      (this.done.length > this.limits.steps || this.bytes > this.limits.bytes)
    ) {
      this.done.shift();
      this.savedAt -= 1;
    }
  }

  undo() {
    const step = this.done.pop();
    if (step) this.undone.push(step);
    return step;
  }

  redo() {
    const step = this.undone.pop();
    if (step) this.done.push(step);
    return step;
  }

  markSaved() {
    this.savedAt = this.done.length;
  }

  get dirty() {
    return this.done.length !== this.savedAt;
  }
}
