// The shape library: shapes saved by jobs (kept edits, inverted catalogs, recipes' own saves)
// and the bundled model's training shapes, as thumbnails that open in the editor.

import { getJson, request } from './api.js';
import { el, toast } from './dom.js';

const PAGE = 24;

/** `training:3` or `saved:NAME` as the API's shape reference, and back. */
export function shapeRef(text) {
  const [kind, ...rest] = (text ?? '').split(':');
  const value = rest.join(':');
  if (kind === 'training' && /^\d+$/.test(value)) return { training: Number(value) };
  if (kind === 'saved' && value) return { saved: value };
  return null;
}

export function refText(ref) {
  return ref.training !== undefined ? `training:${ref.training}` : `saved:${ref.saved}`;
}

export function refName(ref) {
  return ref.training !== undefined ? `training shape ${ref.training}` : ref.saved;
}

// Thumbnails are drawn by the daemon one mesh at a time: ask for two at once, in page order.
const queue = [];
let drawing = 0;

function pump() {
  while (drawing < 2 && queue.length) {
    const { ref, img } = queue.shift();
    if (!img.isConnected) continue;
    drawing += 1;
    request('POST', '/studio/thumbnail', { shape: ref })
      .then((r) => r.blob())
      .then((blob) => { img.src = URL.createObjectURL(blob); })
      .catch((e) => { img.alt = e.message; })
      .finally(() => {
        drawing -= 1;
        pump();
      });
  }
}

/** An `<img>` that fills with the shape's thumbnail once the daemon has drawn it. */
export function thumbnail(ref) {
  const img = el('img', { class: 'thumbnail', alt: refName(ref), dataset: { shape: refText(ref) } });
  queue.push({ ref, img });
  // Once the card is on the page: images of a page already left are skipped.
  setTimeout(pump);
  return img;
}

/**
 * A grid of shape cards; `pick(ref)` is called when one is chosen (the library opens the
 * editor; the editor's donor picker takes the shape).
 */
export async function shapeGrid(root, pick, params = new URLSearchParams()) {
  const offset = Math.max(0, Number(params.get('offset')) || 0);
  const saved = await getJson('/shapes/saved?limit=200');
  const training = await getJson(`/shapes/training?offset=${offset}&limit=${PAGE}`);
  const card = (ref, caption) => el('figure', {
    class: 'shape-card',
    dataset: { shape: refText(ref) },
    onclick: () => pick(ref),
  }, thumbnail(ref), el('figcaption', {}, caption));
  const pager = el('div', { class: 'pager' },
    offset > 0 ? el('a', { href: `#/shapes?offset=${Math.max(0, offset - PAGE)}` }, '« Previous') : '',
    el('span', { class: 'muted' }, `${offset + 1}–${Math.min(offset + PAGE, training.total)} of ${training.total}`),
    offset + PAGE < training.total ? el('a', { href: `#/shapes?offset=${offset + PAGE}`, id: 'next-shapes' }, 'Next »') : '');
  root.append(
    el('h2', {}, 'Saved shapes'),
    saved.length
      ? el('div', { class: 'shape-grid', id: 'saved-shapes' },
        saved.map((s) => card({ saved: s.name }, [el('code', {}, s.name), el('span', { class: 'muted' }, ` job #${s.job_id}`)])))
      : el('p', { class: 'muted' }, 'None yet: shapes that jobs save (kept edits, inversions) appear here.'),
    el('h2', {}, 'Training shapes'),
    el('div', { class: 'shape-grid', id: 'training-shapes' },
      training.shapes.map((s) => card({ training: s.index }, [`#${s.index} `, el('span', { class: 'muted' }, s.name)]))),
    pager);
}

/** `#/shapes?offset=`. */
export async function libraryView(root, params) {
  root.append(el('h1', {}, 'Shapes'), el('p', { class: 'muted' }, 'Click a shape to open it in the editor.'));
  await shapeGrid(root, (ref) => { location.hash = `#/edit?base=${encodeURIComponent(refText(ref))}`; }, params)
    .catch((e) => toast(e.message, 'error'));
  return () => { queue.length = 0; };
}
