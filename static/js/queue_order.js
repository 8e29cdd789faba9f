/**
 * Which image "Next image" hands out: in upload order, or the one the project's model is least sure
 * about first (the server scores the images with the active model; a labeled uncertain image teaches
 * the next fine-tune the most). The choice is kept per project in this browser, so the editor's
 * "save and next" follows the queue page's.
 */

import { h } from './dom.js';
import { preference, setPreference } from './drafts.js';

export const QUEUE_ORDERS = [
  { value: 'upload', option: 'In order', title: 'The images in the order they were uploaded' },
  {
    value: 'uncertain',
    option: 'Least certain first',
    title: "The image the project's model is least sure about first: labeling it teaches the model the most",
  },
];

const key = (pid) => `queueOrder.${pid}`;

/** The project's remembered order ('upload' unless this browser chose another). */
export function queueOrder(pid) {
  const value = preference(key(pid), QUEUE_ORDERS[0].value);
  return QUEUE_ORDERS.some((order) => order.value === value) ? value : QUEUE_ORDERS[0].value;
}

/** The select of the queue page: shows the remembered order and remembers a new choice. */
export function queueOrderSelect(pid) {
  const select = h(
    'select',
    {
      class: 'queue-order',
      'aria-label': 'queue order',
      onchange: () => {
        setPreference(key(pid), select.value);
        select.title = QUEUE_ORDERS.find((order) => order.value === select.value).title;
      },
    },
    ...QUEUE_ORDERS.map((order) => h('option', { value: order.value, title: order.title }, order.option)),
  );
  select.value = queueOrder(pid);
  select.title = QUEUE_ORDERS.find((order) => order.value === select.value).title;
  return select;
}
