// The studio's shell: routes `#/...` to a view, asks for the API token when the daemon wants
// one, and shows which model the daemon serves.

import { getJson, setToken, whenUnauthorized } from './api.js';
import { el, toast } from './dom.js';
import { editorView } from './editor.js';
import { jobView, jobsView, submitView } from './jobs.js';
import { libraryView } from './library.js';

const view = document.getElementById('view');
const tokenForm = document.getElementById('token-form');
let leave = () => {};

whenUnauthorized(() => {
  tokenForm.hidden = false;
  document.getElementById('token').focus();
});

tokenForm.addEventListener('submit', (e) => {
  e.preventDefault();
  setToken(document.getElementById('token').value.trim());
  tokenForm.hidden = true;
  route();
});

async function route() {
  leave();
  leave = () => {};
  const hash = location.hash.replace(/^#/, '');
  const at = hash.indexOf('?');
  const [path, query] = at < 0 ? [hash, ''] : [hash.slice(0, at), hash.slice(at + 1)];
  const parts = path.split('/').filter(Boolean);
  for (const link of document.querySelectorAll('[data-nav]')) {
    link.classList.toggle('active', link.dataset.nav === ({ edit: 'shapes' }[parts[0]] ?? parts[0] ?? 'jobs'));
  }
  view.replaceChildren();
  view.dataset.view = parts.join('/') || 'jobs';
  try {
    if (parts[0] === 'jobs' && parts[1]) leave = await jobView(view, Number(parts[1]));
    else if (parts[0] === 'submit') leave = await submitView(view);
    else if (parts[0] === 'shapes') leave = await libraryView(view, new URLSearchParams(query));
    else if (parts[0] === 'edit') leave = await editorView(view, new URLSearchParams(query));
    else leave = await jobsView(view, new URLSearchParams(query));
  } catch (e) {
    view.append(el('p', { class: 'error' }, e.message));
    if (e.status !== 401) toast(e.message, 'error');
  }
}

async function showModel() {
  try {
    const health = await getJson('/health');
    document.getElementById('model').textContent = `model ${health.model}`;
  } catch {
    // Shown again once a token is given.
  }
}

window.addEventListener('hashchange', route);
showModel();
route();
