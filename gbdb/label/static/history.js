// Undo and redo. Each step records the joints before and after and, for mask edits, the masks
// of the parts it touched, so that undo restores exactly what the user saw. The saved position
// tells whether the current state differs from what is in the database.

export class History {
  constructor(limit = 200) {
    this.limit = limit;
    this.clear();
  }

  clear() {
    this.done = [];
    this.undone = [];
    this.savedAt = 0;
  }

  // step: {joints: [before, after] | undefined, masks: [{part, before, after}] | undefined,
  //        current: [before, after]}
  push(step) {
    if (this.done.length < this.savedAt) this.savedAt = -1; // the saved state is gone for good
    this.done.push(step);
    this.undone = [];
    if (this.done.length > this.limit) {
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
