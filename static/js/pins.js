/**
 * Comments pinned to points of the image: a reviewer shows the labeler where something is wrong.
 *
 * Pins are the reviewers' (the server refuses them from anyone else): in review mode P or the Pin
 * button, then a click on the image and a text, adds one; the list's × removes one. Every change is
 * saved at once with the annotation (the editor's save, which sends `toSend()`). Everyone sees the
 * pins as numbered markers on the canvas, their text on hover and in the side panel's list; hovering
 * an entry of the list lights its marker up.
 *
 * The pins shown are the annotation's, taken again whenever the editor's annotation changes (a load,
 * a save, a restore); a change that could not be saved yet stays here and goes with the next save.
 */

import { fill, h, toolButton } from './dom.js';
import { toImage } from './view.js';

const SVG = 'http://www.w3.org/2000/svg';
export const MAX_PIN_TEXT = 500;

function svgEl(tag, attrs, parent) {
  const node = document.createElementNS(SVG, tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, String(value));
  parent.appendChild(node);
  return node;
}

/**
 * @param {{svg: SVGSVGElement, pins: SVGGElement}} canvas  the view's canvas (buildCanvas)
 * @param {HTMLElement} panel  the side panel's place for the list and the pin form
 * @param {{state: object, subscribe: Function}} store  the editor's
 * @param {{review: boolean, onChange: () => void, say: (text: string, kind?: string) => void}} options
 *   onChange: the pins changed (the editor saves them)
 */
export function attachPins(canvas, panel, store, { review, onChange, say }) {
  let pins = [];
  let placing = false; // the next click on the image gives a new pin's point
  let pending = null; // [x, y] of a new pin waiting for its text

  const text = h('textarea', {
    rows: 2,
    maxlength: MAX_PIN_TEXT,
    placeholder: 'What is wrong here?',
    'aria-label': 'pin comment',
  });
  const form = h(
    'form',
    { class: 'pin-form', hidden: true },
    h('label', {}, 'Comment at this point', text),
    h(
      'div',
      { class: 'buttons' },
      h('button', { type: 'submit', class: 'primary' }, 'Pin'),
      h('button', { type: 'button', onclick: () => cancel() }, 'Cancel'),
    ),
  );
  const list = h('ol', { class: 'pin-list' });
  const heading = h('h3', {});
  panel.replaceChildren(form, heading, list);

  form.addEventListener('submit', (event) => {
    event.preventDefault();
    const comment = text.value.trim();
    if (!comment) {
      say('A pin needs a comment: say what is wrong at that point', 'warn');
      text.focus();
      return;
    }
    const [x, y] = pending;
    pins = [...pins, { x, y, text: comment }];
    closeForm();
    render();
    onChange();
  });
  text.addEventListener('keydown', (event) => {
    if (event.key !== 'Enter' || !(event.ctrlKey || event.metaKey)) return;
    event.preventDefault();
    event.stopPropagation(); // Ctrl+Enter here pins; it must not also reach the editor's "approve"
    form.requestSubmit();
  });

  function closeForm() {
    pending = null;
    form.hidden = true;
    text.value = '';
  }

  function remove(index) {
    pins = pins.filter((_, i) => i !== index);
    render();
    onChange();
  }

  function marker(parent, [x, y], label, title) {
    const g = svgEl('g', { class: 'pin', transform: `translate(${x} ${y})` }, parent);
    svgEl('circle', { class: 'pin-dot', cx: 0, cy: 0 }, g);
    svgEl('text', { class: 'pin-number', 'text-anchor': 'middle', 'dominant-baseline': 'central' }, g).textContent =
      label;
    svgEl('title', {}, g).textContent = title;
    return g;
  }

  function render() {
    canvas.pins.replaceChildren();
    const markers = pins.map((pin, i) => {
      const title = pin.author ? `${pin.text} (${pin.author})` : pin.text;
      const g = marker(canvas.pins, [pin.x, pin.y], String(i + 1), title);
      g.dataset.pinIndex = String(i);
      return g;
    });
    if (pending) marker(canvas.pins, pending, '+', 'the new pin').classList.add('pending');
    panel.hidden = pins.length === 0 && !pending;
    heading.textContent = `Pinned comments (${pins.length})`;
    fill(
      list,
      pins.map((pin, i) =>
        h(
          'li',
          {
            class: 'pin-entry',
            dataset: { pinEntry: String(i) },
            onmouseenter: () => markers[i].classList.add('lit'),
            onmouseleave: () => markers[i].classList.remove('lit'),
          },
          h('span', { class: 'pin-entry-number' }, String(i + 1)),
          h('span', { class: 'pin-text' }, pin.text),
          pin.author ? h('span', { class: 'pin-author' }, pin.author) : null,
          review
            ? toolButton('×', 'Remove this pin (saved at once)', () => remove(i), {
                class: 'pin-remove',
                'aria-label': `Remove pin ${i + 1}`,
              })
            : null,
        ),
      ),
    );
  }

  /** A click on the image while placing: the new pin's point, then its text in the side panel. */
  function onPointerDown(event) {
    if (!placing || event.button !== 0) return;
    event.preventDefault();
    event.stopPropagation(); // the click is the pin's, not a selection or a pan
    const [x, y] = toImage(canvas.svg, store.state.view, event.clientX, event.clientY);
    const { width, height } = store.state.size;
    if (!(x >= 0 && x <= width && y >= 0 && y <= height)) {
      say('Click inside the image to pin a comment there (Esc cancels)', 'warn');
      return;
    }
    setPlacing(false);
    pending = [Math.round(x * 10) / 10, Math.round(y * 10) / 10];
    form.hidden = false;
    render();
    text.focus();
  }

  function setPlacing(on) {
    placing = on;
    canvas.svg.classList.toggle('pinning', on);
  }

  /** Stop placing a pin, or close the form of one; whether there was anything to cancel. */
  function cancel() {
    const busy = placing || pending !== null;
    setPlacing(false);
    if (pending) {
      closeForm();
      render();
    }
    return busy;
  }

  const unsubscribe = store.subscribe((state, previous) => {
    if (state.annotation === previous.annotation) return;
    pins = (state.annotation?.pins || []).map((pin) => ({ ...pin }));
    render();
  });
  canvas.svg.addEventListener('pointerdown', onPointerDown, true);
  render();

  return {
    /** Start placing a pin: the next click on the image says where. */
    start() {
      if (!review) return;
      cancel();
      setPlacing(true);
      say('Click the point of the image to pin a comment to (Esc cancels)', 'info');
    },
    cancel,
    /** The pins for a save: a pin the server has keeps its author, a new one gets the saver's name there. */
    toSend: () => pins.map(({ x, y, text: comment, author }) => ({ x, y, text: comment, author: author || null })),
    destroy() {
      unsubscribe();
      canvas.svg.removeEventListener('pointerdown', onPointerDown, true);
    },
  };
}
