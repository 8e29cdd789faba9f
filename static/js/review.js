/**
 * What the side panel says about the work on an image, beside its rows: in review mode who submitted
 * it and the labelers' active time on it (the server sums the active seconds of their saves), and in
 * both modes the reviewers' earlier rejections. A rejected image the labeler fixed and submitted
 * again is no longer "rejected", so its rejection comment is found in the history.
 */

import { fill, formatTime, h } from './dom.js';

/** 200 -> "3 min 20 s"; 45 -> "45 s"; 4000 -> "1 h 6 min". */
export function formatDuration(seconds) {
  const total = Math.round(seconds);
  if (total < 60) return `${total} s`;
  const minutes = Math.floor(total / 60);
  if (minutes < 60) return `${minutes} min ${total % 60} s`;
  return `${Math.floor(minutes / 60)} h ${minutes % 60} min`;
}

/** "Submitted by NAME · active 3 min 20 s", or null for an image nobody has submitted. */
export function submittedLine(image) {
  if (!image.submitted_by) return null;
  return `Submitted by ${image.submitted_by} · active ${formatDuration(image.active_seconds || 0)}`;
}

/** The rejections with a comment in `history` (newest first), but `shownVersion`'s: the panel shows that one. */
export function earlierRejections(history, shownVersion) {
  return history.filter((r) => r.status === 'rejected' && r.comment && r.version !== shownVersion);
}

/**
 * Fill `node` for `image` and its `history` (GET /history); `shownVersion` is the version whose comment
 * the editor shows already (null: none). The node is hidden when there is nothing to say.
 */
export function renderReviewInfo(node, { image, history, shownVersion, review }) {
  const line = review ? submittedLine(image) : null;
  const rejections = earlierRejections(history, shownVersion);
  node.hidden = !line && rejections.length === 0;
  fill(
    node,
    line ? h('p', { class: 'submitted-by' }, line) : null,
    rejections.length
      ? h(
          'div',
          { class: 'earlier-rejections' },
          h('strong', {}, rejections.length === 1 ? 'Rejected earlier' : `Rejected earlier ${rejections.length} times`),
          h(
            'ul',
            {},
            rejections.map((r) =>
              h(
                'li',
                { dataset: { version: String(r.version) } },
                h(
                  'span',
                  { class: 'who' },
                  `${r.updated_by || 'someone'} · v${r.version} · ${formatTime(r.updated_at)}`,
                ),
                h('p', {}, r.comment),
              ),
            ),
          ),
        )
      : null,
  );
}
