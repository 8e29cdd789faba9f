/**
 * Keyboard shortcuts: one table that both handles the keys and draws the help overlay (?), so the
 * overlay can never disagree with what the keys do.
 *
 * A binding's `keys` are written as the help shows them ("Ctrl+Shift+Z"); Cmd counts as Ctrl on a
 * Mac. `run(actions, event)` gets the editor's actions (see session.js); when it returns false the
 * key is left to the browser.
 */

/**
 * @typedef {object} Binding
 * @property {string[]} keys      as shown in the help (and matched against `keyName`)
 * @property {string[]} [aliases] also matched, not shown ("=" is "+" without Shift)
 * @property {string} help
 * @property {string} group
 * @property {(a: object, e: KeyboardEvent) => (boolean|void)} [run]  none: a mouse gesture, for the help only
 */

/** @type {Binding[]} */
export const EDITOR_KEYS = [
  {
    group: 'File',
    keys: ['Ctrl+S'],
    help: 'Save now (edits are also saved by themselves once you pause, and when you change image)',
    run: (a) => a.save(),
  },
  {
    group: 'File',
    keys: ['D'],
    help: "Discard the unsaved edits and load the server's version (asks first)",
    run: (a) => a.discard(),
  },
  {
    group: 'File',
    keys: ['Ctrl+Enter'],
    help: 'Submit and open the next image (review mode: approve and next)',
    run: (a) => a.finish(),
  },
  {
    group: 'File',
    keys: ['Ctrl+Z'],
    help: 'Undo (while drawing: the last point)',
    run: (a) => a.dispatch({ type: 'undo' }),
  },
  { group: 'File', keys: ['Ctrl+Shift+Z', 'Ctrl+Y'], help: 'Redo', run: (a) => a.dispatch({ type: 'redo' }) },
  { group: 'File', keys: ['?'], help: 'Show or hide this help', run: (a) => a.dispatch({ type: 'help' }) },
  {
    group: 'File',
    keys: ['F6', 'Shift+F6'],
    help: 'Move the focus to the next / previous part of the page: toolbar, image, side panel',
    run: (a, e) => a.focusRegion(e.shiftKey ? -1 : 1),
  },

  {
    group: 'Review',
    keys: ['Shift+R'],
    help: 'Reject: open the reject form (write what to fix, then Ctrl+Enter rejects and opens the next image)',
    run: (a) => a.reject(),
  },
  {
    group: 'Review',
    keys: ['P'],
    help: 'Pin a comment to a point (review mode): then click the point and write the comment',
    run: (a) => a.pin(),
  },

  {
    group: 'Rows',
    keys: ['Tab', 'Shift+Tab'],
    help: 'Select the next / previous visible row, by number; past the last one, on to the side panel',
    run: (a, e) => a.tabRows(e.shiftKey ? -1 : 1),
  },
  {
    group: 'Rows',
    keys: ['A'],
    help: 'Accept the selected pre-label (it becomes a confirmed row)',
    run: (a) => a.edit('accept'),
  },
  {
    group: 'Rows',
    keys: ['Shift+A'],
    help: 'Accept every pre-label at or above the threshold',
    run: (a) => a.edit('acceptVisible'),
  },
  {
    group: 'Rows',
    keys: ['S'],
    help: 'Snap the selected row (no row selected: every visible row) onto the plants',
    run: (a) => a.snap(),
  },
  {
    group: 'Rows',
    keys: ['C'],
    help: 'Click-to-row: then click a row of plants, and the whole row is added, found by the model',
    run: (a) => a.pickRow(),
  },
  {
    group: 'Rows',
    keys: ['E'],
    help: 'Redraw part of the selected row: click along the right path from where it goes wrong, Enter',
    run: (a) => a.dispatch({ type: 'redrawStart' }),
  },
  {
    group: 'Rows',
    keys: ['R'],
    help: 'Simplify the selected row to 4 vertices that draw the same curve (then each drag bends it smoothly)',
    run: (a) => a.edit('simplify'),
  },
  {
    group: 'Rows',
    keys: ['N'],
    help: 'Draw a new row: click its points, Enter finishes, Esc cancels',
    run: (a) => a.dispatch({ type: 'drawStart' }),
  },
  {
    group: 'Rows',
    keys: ['Enter'],
    help: 'Finish the row being drawn',
    run: (a) => a.drawing() && a.dispatch({ type: 'drawFinish' }),
  },
  {
    group: 'Rows',
    keys: ['Delete', 'Backspace'],
    aliases: ['Shift+Delete', 'Shift+Backspace'],
    help: 'Delete the selected rows, whichever of their vertices is selected (drawing: remove the last point)',
    run: (a) => {
      if (a.drawing()) a.dispatch({ type: 'drawBack' });
      else a.edit('deleteSelected');
    },
  },
  {
    group: 'Rows',
    keys: ['X', 'Shift+X'],
    help: 'Delete the hidden rows (below the threshold or hidden by their eye) / every pre-label: one undo step',
    run: (a, e) => a.edit(e.shiftKey ? 'deletePrelabels' : 'deleteHidden'),
  },
  {
    group: 'Rows',
    keys: ['V', 'Shift+V'],
    help: 'Hide the selected rows (kept and saved) / show every row hidden so',
    run: (a, e) => a.dispatch({ type: e.shiftKey ? 'showHidden' : 'hideSelected' }),
  },
  {
    group: 'Rows',
    keys: ['L'],
    help: 'Lock / unlock the selected rows: a locked row cannot be moved, changed or deleted',
    run: (a) => a.dispatch({ type: 'lockSelected' }),
  },
  {
    group: 'Rows',
    keys: ['Alt+Delete', 'Alt+Backspace'],
    help: 'Delete the selected vertex (select one with [ and ], or Alt+click a vertex)',
    run: (a) => a.edit('deleteVertex'),
  },
  {
    group: 'Rows',
    keys: ['Escape'],
    help: 'Cancel drawing or dragging, close dialogs, clear the selection',
    run: (a) => a.escape(),
  },
  {
    group: 'Rows',
    keys: ['H'],
    help: 'Hide / show all rows (look at the bare image)',
    run: (a) => a.dispatch({ type: 'toggleRows' }),
  },

  {
    group: 'Vertices',
    keys: [']', '['],
    help: 'Select the next / previous vertex of the selected row',
    run: (a, e) => a.dispatch({ type: 'vertexStep', step: e.key === ']' ? 1 : -1 }),
  },
  {
    group: 'Vertices',
    keys: ['←', '→', '↑', '↓'],
    help: 'Move the selected vertex 1 px (Shift: 10 px); no vertex selected: pan',
    run: (a, e) => a.arrow(e),
  },
  {
    group: 'Vertices',
    keys: ['I'],
    help: 'Insert a vertex after the selected one (halfway to the next)',
    run: (a) => a.edit('insertVertexAfter'),
  },

  { group: 'Mouse', keys: ['Drag vertex'], help: 'Move it; the curve follows' },
  {
    group: 'Mouse',
    keys: ['Click curve'],
    help: 'Select the row; on the selected row: insert a vertex there',
  },
  { group: 'Mouse', keys: ['Shift+drag row'], help: 'Move the whole row' },
  { group: 'Mouse', keys: ['Ctrl+click row'], help: 'Add the row to the selection, or take it out' },
  {
    group: 'Mouse',
    keys: ['Ctrl+drag'],
    help: 'On empty space: select the rows through the box (Ctrl+Shift: add them)',
  },
  { group: 'Mouse', keys: ['Alt+click vertex'], help: 'Delete the vertex' },
  { group: 'Mouse', keys: ['Wheel', 'Space+drag'], help: 'Zoom at the cursor; pan (or drag empty space)' },

  {
    group: 'View',
    keys: ['+', '-'],
    aliases: ['='],
    help: 'Zoom in / out',
    run: (a, e) => a.zoomBy(e.key === '-' ? 1 / 1.25 : 1.25),
  },
  { group: 'View', keys: ['0', 'F'], help: 'Fit the image in the window', run: (a) => a.fitView() },
  {
    group: 'View',
    keys: ['1 … 9'],
    help: 'Confidence threshold 0.1 … 0.9',
    run: (a, e) => a.threshold(Number(e.key) / 10),
  },
  {
    group: 'View',
    keys: [',', '.'],
    help: 'Threshold down / up by 0.05',
    run: (a, e) => a.threshold(a.thresholdValue() + (e.key === ',' ? -0.05 : 0.05)),
  },
  {
    group: 'View',
    keys: ['T'],
    help: "Reset the threshold to the project's (its last pre-label job's), forgetting your own",
    run: (a) => a.resetThreshold(),
  },
];

const ARROWS = { ArrowLeft: '←', ArrowRight: '→', ArrowUp: '↑', ArrowDown: '↓' };

/** "Ctrl+Shift+Z" for a key event, in the spelling the table uses. */
export function keyName(event) {
  let key = ARROWS[event.key] || event.key;
  if (key.length === 1) key = key.toUpperCase();
  if (/^[1-9]$/.test(key)) key = '1 … 9';
  const printable = key.length === 1 && !/[A-Z]/.test(key); // "?", "+", "[": Shift is part of the character
  const parts = [];
  if (event.ctrlKey || event.metaKey) parts.push('Ctrl');
  if (event.altKey) parts.push('Alt');
  if (event.shiftKey && !printable && !ARROWS[event.key] && key !== '1 … 9') parts.push('Shift');
  parts.push(key);
  return parts.join('+');
}

const NOT_TEXT = new Set(['range', 'checkbox', 'radio', 'button', 'submit']);

/** Whether keys typed at `target` are text for it (a slider or a button takes no text). */
export function typing(target) {
  if (!(target instanceof HTMLElement)) return false;
  if (target.isContentEditable || target.tagName === 'TEXTAREA' || target.tagName === 'SELECT') return true;
  return target.tagName === 'INPUT' && !NOT_TEXT.has(target.type);
}

/** Keys a focused control uses itself (a button's Enter, a slider's arrows, Tab between controls). */
const NAVIGATION = new Set(['Tab', 'Shift+Tab', 'Enter', '←', '→', '↑', '↓']);

function control(target) {
  return target instanceof HTMLElement && /^(BUTTON|A|INPUT|SELECT|TEXTAREA)$/.test(target.tagName);
}

/**
 * Handle `bindings` on window for as long as the returned function is not called.
 * Keys typed into a text field are the field's, except Escape, Ctrl+S / Ctrl+Enter and F6.
 */
export function bindKeys(bindings, actions) {
  const table = new Map();
  for (const binding of bindings) {
    if (binding.run) for (const key of [...binding.keys, ...(binding.aliases || [])]) table.set(key, binding);
  }
  function onKeyDown(event) {
    const name = keyName(event);
    const binding = table.get(name);
    if (!binding) return;
    if (typing(event.target) && !['Escape', 'Ctrl+S', 'Ctrl+Enter', 'F6', 'Shift+F6'].includes(name)) return;
    if (control(event.target) && NAVIGATION.has(name)) return;
    if (binding.run(actions, event) === false) return;
    event.preventDefault();
    event.stopPropagation();
  }
  window.addEventListener('keydown', onKeyDown);
  return () => window.removeEventListener('keydown', onKeyDown);
}

/** The help overlay's content, grouped as in the table. */
export function helpTable(bindings) {
  const groups = new Map();
  for (const binding of bindings) {
    if (!groups.has(binding.group)) groups.set(binding.group, []);
    groups.get(binding.group).push(binding);
  }
  const section = document.createElement('div');
  section.className = 'help-grid';
  for (const [group, items] of groups) {
    const block = document.createElement('section');
    const title = document.createElement('h3');
    title.textContent = group;
    const list = document.createElement('dl');
    for (const item of items) {
      const dt = document.createElement('dt');
      item.keys.forEach((key, i) => {
        if (i) dt.append(' ');
        const kbd = document.createElement('kbd');
        kbd.textContent = key;
        dt.append(kbd);
      });
      const dd = document.createElement('dd');
      dd.textContent = item.help;
      list.append(dt, dd);
    }
    block.append(title, list);
    section.append(block);
  }
  return section;
}
