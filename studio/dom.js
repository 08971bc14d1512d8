// Building the page: elements from data through text nodes only (never innerHTML), so nothing
// a job wrote can become markup.

/** `el('a', { href: '#/jobs', class: 'x', onclick: f }, 'text', child)`. */
export function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attributes)) {
    if (value === undefined || value === null || value === false) continue;
    if (name.startsWith('on')) node.addEventListener(name.slice(2), value);
    else if (name === 'dataset') Object.assign(node.dataset, value);
    // Through the CSSOM: the page's content security policy refuses inline style attributes.
    else if (name === 'style') Object.assign(node.style, value);
    else node.setAttribute(name, value === true ? '' : String(value));
  }
  node.append(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

/** A state badge: `queued`, `running`, `succeeded`, `failed`, `cancelled`. */
export const badge = (state) => el('span', { class: `badge ${state}`, dataset: { state } }, state);

export function formatTime(ms) {
  return ms ? new Date(ms).toLocaleString(undefined, { dateStyle: 'short', timeStyle: 'medium' }) : '';
}

export function formatDuration(job) {
  if (!job.started_ms) return '';
  const seconds = ((job.finished_ms ?? Date.now()) - job.started_ms) / 1000;
  return seconds < 60 ? `${seconds.toFixed(1)} s` : `${Math.floor(seconds / 60)} min ${Math.round(seconds % 60)} s`;
}

export function formatBytes(n) {
  if (n < 1024) return `${n} B`;
  if (n < 1 << 20) return `${(n / 1024).toFixed(1)} KiB`;
  return `${(n / (1 << 20)).toFixed(1)} MiB`;
}

let toastTimer;

/** A short message at the foot of the page. */
export function toast(message, kind = 'info') {
  const box = document.getElementById('toast');
  box.textContent = message;
  box.className = kind;
  box.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { box.hidden = true; }, 5000);
}

/** Saves `url` as `name` through a temporary link; a `blob:` URL is released afterwards. */
export function saveAs(url, name) {
  const link = el('a', { href: url, download: name });
  document.body.append(link);
  link.click();
  link.remove();
  if (url.startsWith('blob:')) setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/** Copy and Download buttons for a recipe's text (the file made when asked for). */
export function recipeButtons(text, name) {
  return [
    el('button', { type: 'button', class: 'small', onclick: () => navigator.clipboard?.writeText(text).then(() => toast('recipe copied')) }, 'Copy'),
    ' ',
    el('button', {
      type: 'button',
      class: 'small',
      onclick: () => saveAs(URL.createObjectURL(new Blob([text], { type: 'text/plain' })), name),
    }, 'Download'),
  ];
}
