/**
 * Reversible edit commands. Every change to an image's rows is one of these, so undo and redo are
 * exact for every edit: a command knows how to apply itself to a rows array and how to take itself
 * back, and never mutates the array or the rows it is given (rows are immutable values).
 *
 * @typedef {object} Command
 * @property {string} label                 what the status bar says ("Move vertex", "Accept 4 rows")
 * @property {(rows: object[]) => object[]} apply
 * @property {(rows: object[]) => object[]} revert
 * @property {string|null} [rowId]          the row to select after apply/revert, if any
 */

/** Replace one row by another version of itself (same id): vertex moved, inserted, deleted, accepted. */
export function replaceRow(label, before, after) {
  const swap = (from, to) => (rows) => rows.map((row) => (row.id === from.id ? to : row));
  return { label, apply: swap(before, after), revert: swap(after, before), rowId: after.id };
}

/** Add a new row at `index` (the end by default). */
export function addRow(label, row, index = Infinity) {
  return {
    label,
    apply: (rows) => {
      const next = rows.slice();
      next.splice(Math.min(index, rows.length), 0, row);
      return next;
    },
    revert: (rows) => rows.filter((r) => r.id !== row.id),
    rowId: row.id,
  };
}

/** Remove a row; undo puts it back where it was. */
export function removeRow(label, row, index) {
  const inverse = addRow(label, row, index);
  return { label, apply: inverse.revert, revert: inverse.apply, rowId: null };
}

/** Several commands as one undo step ("accept all above threshold"). */
export function batch(label, commands) {
  return {
    label,
    apply: (rows) => commands.reduce((acc, command) => command.apply(acc), rows),
    revert: (rows) => commands.reduceRight((acc, command) => command.revert(acc), rows),
    rowId: null,
  };
}

/** Replace every row (taking the other version in a conflict): undo gives the labeler's rows back. */
export function setRows(label, before, after) {
  return { label, apply: () => after, revert: () => before, rowId: null };
}
