// The jobs dashboard: the queue and history with filters and paging, kept live by the
// daemon's event feed; one job's page (events, parameters, recipe, artifacts in 3D, lineage);
// and the submit form.

import { blobUrl, follow, getBytes, getJson, postJson, request } from './api.js';
import { badge, el, formatBytes, formatDuration, formatTime, recipeButtons, saveAs, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { Viewer } from './viewer.js';

const PAGE = 25;
const STATES = ['queued', 'running', 'succeeded', 'failed', 'cancelled'];
const TERMINAL = new Set(['succeeded', 'failed', 'cancelled']);

/** Local midnight of a `YYYY-MM-DD` date, in ms; the next midnight when `end`. */
function dayMs(date, end) {
  const [y, m, d] = date.split('-').map(Number);
  return new Date(y, m - 1, d + (end ? 1 : 0)).getTime();
}

function actions(job, changed) {
  const act = (label, verb) => el('button', {
    class: 'small',
    dataset: { action: verb },
    onclick: async (e) => {
      e.preventDefault();
      try {
        await postJson(`/jobs/${job.id}/${verb}`);
        toast(`job ${job.id}: ${verb} sent`);
        changed();
      } catch (err) {
        toast(`job ${job.id}: ${err.message}`, 'error');
      }
    },
  }, label);
  return [
    !TERMINAL.has(job.state) && !job.cancel_requested ? act('Cancel', 'cancel') : null,
    job.state === 'failed' || job.state === 'cancelled' ? act('Retry', 'retry') : null,
  ];
}

/** `#/jobs?state=&recipe=&pipeline=&since=&until=&before=&size=`. */
export async function jobsView(root, params) {
  const recipes = await getJson('/recipes').catch(() => []);
  const field = (name) => params.get(name) ?? '';
  const form = el('form', { class: 'filters', id: 'job-filters' },
    el('label', {}, 'State ', el('select', { name: 'state' },
      el('option', { value: '' }, 'any'),
      STATES.map((s) => el('option', { value: s, selected: field('state') === s }, s)))),
    el('label', {}, 'Recipe ', el('input', { name: 'recipe', list: 'recipe-names', value: field('recipe'), size: 18 })),
    el('datalist', { id: 'recipe-names' }, recipes.map((r) => el('option', { value: r }))),
    el('label', {}, 'Pipeline ', el('input', { name: 'pipeline', value: field('pipeline'), size: 14 })),
    el('label', {}, 'From ', el('input', { name: 'since', type: 'date', value: field('since') })),
    el('label', {}, 'to ', el('input', { name: 'until', type: 'date', value: field('until') })),
    el('button', { type: 'submit' }, 'Filter'),
    el('a', { href: '#/jobs', class: 'button-link' }, 'Clear'));
  form.addEventListener('submit', (e) => {
    e.preventDefault();
    const query = new URLSearchParams();
    for (const [k, v] of new FormData(form)) if (v) query.set(k, v);
    location.hash = `#/jobs?${query}`;
  });

  const body = el('tbody');
  const pager = el('div', { class: 'pager' });
  const live = el('span', { class: 'muted live', id: 'live' }, 'connecting…');
  root.append(
    el('h1', {}, 'Jobs ', live),
    form,
    el('table', { class: 'jobs', id: 'jobs' },
      el('thead', {}, el('tr', {},
        ['Job', 'State', 'Recipe', 'Pipeline', 'Attempts', 'Created', 'Took', ''].map((h) => el('th', {}, h)))),
      body),
    pager);

  const size = Math.max(1, Math.min(500, Number(field('size')) || PAGE));
  const query = new URLSearchParams({ limit: String(size + 1) });
  for (const name of ['state', 'recipe', 'pipeline', 'before']) if (field(name)) query.set(name, field(name));
  if (field('since')) query.set('since_ms', String(dayMs(field('since'), false)));
  if (field('until')) query.set('until_ms', String(dayMs(field('until'), true)));

  const load = async () => {
    const jobs = await getJson(`/jobs?${query}`);
    const page = jobs.slice(0, size);
    body.replaceChildren(...page.map((job) => el('tr', { dataset: { job: job.id } },
      el('td', {}, el('a', { href: `#/jobs/${job.id}` }, `#${job.id}`)),
      el('td', {}, badge(job.state), job.cancel_requested && !TERMINAL.has(job.state) ? ' cancelling' : ''),
      el('td', {}, job.recipe_name),
      el('td', {}, job.pipeline ?? ''),
      el('td', {}, `${job.attempts} / ${job.max_attempts}`),
      el('td', {}, formatTime(job.created_ms)),
      el('td', {}, formatDuration(job)),
      el('td', {}, actions(job, load)))));
    if (!page.length) body.append(el('tr', {}, el('td', { colspan: 8, class: 'muted' }, 'No jobs match.')));
    const older = new URLSearchParams(params);
    if (page.length) older.set('before', String(page[page.length - 1].id));
    pager.replaceChildren(
      field('before') ? el('a', { href: `#/jobs?${new URLSearchParams([...params].filter(([k]) => k !== 'before'))}` }, '« Newest') : '',
      jobs.length > size ? el('a', { href: `#/jobs?${older}`, id: 'older' }, 'Older »') : '');
  };
  await load();

  // Every event of any job may change the page: reload it at most twice a second.
  let pending = null;
  const stop = follow('/events', null, () => {
    if (pending) return;
    pending = setTimeout(() => {
      pending = null;
      load().catch((e) => toast(e.message, 'error'));
    }, 500);
  }, { onOpen: () => { live.textContent = 'live'; } });
  return () => {
    stop();
    clearTimeout(pending);
  };
}

function eventSummary(event) {
  const d = event.data ?? {};
  switch (event.kind) {
    case 'state': return [d.state, d.error?.message ?? d.error ?? '', d.reason ?? ''].filter(Boolean).join(': ');
    case 'log': return d.message ?? '';
    case 'progress': return `${d.done ?? ''}${d.total ? ` / ${d.total}` : ''} ${d.what ?? ''}`.trim();
    case 'artifact': return `${d.name} (${formatBytes(d.bytes ?? 0)})`;
    case 'operation': return d.name ?? '';
    default: return JSON.stringify(d);
  }
}

async function showArtifact(job, artifact, box) {
  const path = `/jobs/${job.id}/artifacts/${encodeURIComponent(artifact.name)}`;
  if (artifact.name.endsWith('.png')) {
    box.append(el('img', { src: await blobUrl(path), alt: artifact.name, class: 'preview' }));
  } else if (artifact.name.endsWith('.glb')) {
    const canvas = el('canvas', { class: 'viewer', dataset: { artifact: artifact.name } });
    box.append(canvas);
    const viewer = new Viewer(canvas);
    viewer.setMesh(parseGlb(await getBytes(path)));
    return viewer;
  }
  return null;
}

function lineageTree(l) {
  const jobLink = (id) => el('a', { href: `#/jobs/${id}` }, `job #${id}`);
  const input = (i) => i.kind === 'file'
    ? el('li', {}, 'file ', el('code', {}, i.path), el('span', { class: 'muted' }, ` ${i.sha256.slice(0, 12)}`))
    : el('li', {}, 'shape ', el('code', {}, i.name), ' saved by ',
      i.made_by ? [jobLink(i.made_by.job), el('ul', {}, lineageNode(i.made_by))] : 'an unknown job');
  const lineageNode = (node) => [
    el('li', {}, jobLink(node.job), ' ', badge(node.state), ` ${node.recipe} · model ${node.model}`,
      node.replay_of ? [' · replays ', jobLink(node.replay_of)] : ''),
    node.inputs.length ? el('li', {}, 'inputs', el('ul', {}, node.inputs.map(input))) : null,
    node.artifacts.length ? el('li', {}, 'artifacts', el('ul', {}, node.artifacts.map((a) =>
      el('li', {}, el('code', {}, a.name), el('span', { class: 'muted' }, ` ${a.sha256.slice(0, 12)}`))))) : null,
  ];
  return el('ul', { class: 'lineage', id: 'lineage' }, lineageNode(l));
}

/** `#/jobs/ID`. */
export async function jobView(root, id) {
  const header = el('div', { class: 'job-header' });
  const events = el('tbody');
  const artifacts = el('div', { class: 'artifacts', id: 'artifacts' });
  const lineage = el('div');
  const details = el('div', { class: 'details' });
  root.append(header, details,
    el('h2', {}, 'Artifacts'), artifacts,
    el('h2', {}, 'Lineage'), lineage,
    el('h2', {}, 'Events'), el('table', { class: 'events', id: 'events' },
      el('thead', {}, el('tr', {}, ['#', 'Time', 'Kind', ''].map((h) => el('th', {}, h)))), events));

  // Artifacts on the page by name and content: one that is still listed keeps its figure and
  // viewer when another arrives, so a drawn mesh is not reloaded.
  const shown = new Map();
  const dispose = (figure) => {
    figure.gone = true;
    figure.viewer?.dispose();
  };
  let shownKey = '';
  const refresh = async () => {
    const job = await getJson(`/jobs/${id}`);
    header.replaceChildren(el('h1', {}, `Job #${job.id} `, badge(job.state)),
      el('p', { class: 'muted' }, `${job.recipe_name} · model ${job.model_id} · created ${formatTime(job.created_ms)}`,
        job.started_ms ? ` · took ${formatDuration(job)}` : '', job.pipeline ? ` · pipeline ${job.pipeline}` : ''),
      el('div', {}, actions(job, refresh)));
    details.replaceChildren(
      job.error ? el('section', { class: 'error' }, el('h2', {}, 'Error'), el('pre', {}, JSON.stringify(job.error, null, 2))) : '',
      el('section', {}, el('h2', {}, 'Parameters'), el('pre', { id: 'params' }, JSON.stringify(job.params, null, 2))),
      el('section', {}, el('h2', {}, 'Recipe ', recipeButtons(job.recipe_text, job.recipe_name)),
      el('pre', { class: 'recipe', id: 'recipe' }, job.recipe_text)));
    const list = await getJson(`/jobs/${id}/artifacts`);
    const keys = list.map((a) => `${a.name} ${a.sha256}`);
    if (keys.join() !== shownKey) {
      shownKey = keys.join();
      for (const [key, figure] of shown) {
        if (!keys.includes(key)) {
          dispose(figure);
          shown.delete(key);
        }
      }
      artifacts.replaceChildren(...list.map((a, i) => {
        if (!shown.has(keys[i])) {
          const box = el('figure', { dataset: { artifact: a.name } });
          box.append(el('figcaption', {}, el('code', {}, a.name), ` ${formatBytes(a.bytes)} `,
            el('button', { class: 'small', onclick: async () => saveAs(await blobUrl(`/jobs/${id}/artifacts/${encodeURIComponent(a.name)}`), a.name) }, 'Download')));
          const figure = { box, viewer: null, gone: false };
          showArtifact(job, a, box).then((v) => { figure.viewer = v; if (figure.gone) v?.dispose(); }).catch((e) => box.append(el('p', { class: 'error' }, e.message)));
          shown.set(keys[i], figure);
        }
        return shown.get(keys[i]).box;
      }));
      if (!list.length) artifacts.append(el('p', { class: 'muted' }, TERMINAL.has(job.state) ? 'None.' : 'None yet.'));
    }
    lineage.replaceChildren(lineageTree(await getJson(`/jobs/${id}/lineage`)));
  };
  await refresh();

  let pending = null;
  const later = () => {
    pending ??= setTimeout(() => {
      pending = null;
      refresh().catch((e) => toast(e.message, 'error'));
    }, 300);
  };
  const stop = follow(`/jobs/${id}/events`, 0, (kind, event) => {
    events.append(el('tr', { dataset: { kind } },
      el('td', {}, String(event.id)), el('td', {}, formatTime(event.at_ms)),
      el('td', {}, kind), el('td', {}, eventSummary(event))));
    if (kind === 'state' || kind === 'artifact') later();
  }, { onEnd: later });
  return () => {
    stop();
    clearTimeout(pending);
    shown.forEach(dispose);
  };
}

/** `#/submit`: a named recipe or a script, parameters, priority. */
export async function submitView(root) {
  const names = await getJson('/recipes');
  const select = el('select', { name: 'recipe', id: 'recipe-name' }, names.map((n) => el('option', { value: n }, n)));
  const text = el('textarea', { name: 'recipe_text', id: 'recipe-text', rows: 18, spellcheck: false });
  const params = el('textarea', { name: 'params', id: 'params-text', rows: 4, spellcheck: false }, '{}');
  const priority = el('input', { name: 'priority', type: 'number', value: 0, size: 4 });
  const status = el('p', { id: 'submit-status', class: 'muted' });
  let original = '';
  const pick = async () => {
    const r = await getJson(`/recipes/${encodeURIComponent(select.value)}`);
    original = r.text;
    text.value = r.text;
  };
  select.addEventListener('change', () => pick().catch((e) => toast(e.message, 'error')));
  const body = () => {
    let parsed;
    try {
      parsed = JSON.parse(params.value || '{}');
    } catch (e) {
      throw new Error(`parameters: ${e.message}`);
    }
    const edited = text.value !== original;
    return {
      ...(edited
        ? { recipe_text: text.value, recipe_name: select.value.replace(/\.rhai$/, '-edited.rhai') }
        : { recipe: select.value }),
      params: parsed,
      priority: Number(priority.value) || 0,
    };
  };
  const run = (verb) => async (e) => {
    e.preventDefault();
    status.className = 'muted';
    try {
      if (verb === 'validate') {
        await postJson('/validate', body());
        status.textContent = 'The recipe compiles.';
      } else {
        const job = await (await request('POST', '/jobs', body())).json();
        location.hash = `#/jobs/${job.id}`;
      }
    } catch (err) {
      status.className = 'error';
      status.textContent = err.message;
    }
  };
  root.append(el('h1', {}, 'Submit a job'),
    el('form', { class: 'submit', id: 'submit-form', onsubmit: run('submit') },
      el('label', {}, 'Recipe ', select, el('span', { class: 'muted' }, ' (edit the text below to submit your own version)')),
      text,
      el('label', {}, 'Parameters (JSON) ', params),
      el('label', {}, 'Priority ', priority),
      el('div', {}, el('button', { type: 'button', onclick: run('validate') }, 'Validate'), ' ',
        el('button', { type: 'submit', id: 'submit-job' }, 'Submit')),
      status));
  if (names.length) await pick();
  return () => {};
}
