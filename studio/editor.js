// The editor: one shape in 3D with its parts coloured. Hover highlights a part, click selects
// it, shift-click adds or removes one, shift-drag selects by box; the selection moves with the
// gizmo's arrows or the numeric fields, rotates and scales with the fields, swaps for or takes
// in parts of a donor picked the same way, interpolates toward it with a slider, or goes.
// Every change is one edit in a list (undo and redo walk it); the daemon decodes the list,
// coarse while dragging and at 256^3 once it settles, and "Keep" turns it into a job whose
// recipe is the list written out.

import { request } from './api.js';
import { el, recipeButtons, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { refName, refText, shapeGrid, shapeRef } from './library.js';
import { PART_COLORS, Viewer } from './viewer.js';

const COARSE = 64;
const FINE = 256;
const AXIS_NAMES = ['x', 'y', 'z'];

/** The decodes of one shape's edit lists: one request at a time, the newest list wins. */
class Decoder {
  constructor(show, failed) {
    this.show = show;
    this.failed = failed;
    this.busy = false;
    this.next = null;
    this.asked = 0;
    this.shown = 0;
  }

  /** Asks for `body` at `resolution`; `edit` is the index of a new edit to undo if refused. */
  want(body, resolution, edit = null) {
    this.next = { body: { ...body, resolution }, seq: ++this.asked, edit };
    this.pump();
  }

  async pump() {
    if (this.busy || !this.next) return;
    const job = this.next;
    this.next = null;
    this.busy = true;
    const started = performance.now();
    try {
      const response = await request('POST', '/studio/preview', job.body);
      const parts = JSON.parse(response.headers.get('x-spaghetti-parts') ?? 'null');
      const mesh = parseGlb(await response.arrayBuffer());
      if (job.seq > this.shown) {
        this.shown = job.seq;
        this.show(mesh, parts, job.body.resolution, performance.now() - started);
      }
    } catch (e) {
      this.failed(e, job);
    } finally {
      this.busy = false;
      this.pump();
    }
  }
}

function numberField(id, value, step = 0.01) {
  return el('input', { id, type: 'number', value, step, size: 6, class: 'number' });
}

const read = (id) => Number(document.getElementById(id).value) || 0;

/** An edit in words, as the recipe it becomes will read. */
function describe(edit) {
  const parts = (p) => (p ? `[${p.join(', ')}]` : 'all parts');
  const v = (a) => `(${a.map((x) => +x.toFixed(3)).join(', ')})`;
  const mirror = edit.mirror ? ' + twins' : '';
  switch (edit.op) {
    case 'translate': return `move ${parts(edit.parts)}${mirror} by ${v(edit.offset)}`;
    case 'rotate': return `rotate ${parts(edit.parts)}${mirror} ${edit.degrees}° about ${v(edit.axis)}`;
    case 'scale': return `scale ${parts(edit.parts)}${mirror} by ${v(edit.factors)}`;
    case 'replace': return `swap ${parts(edit.parts)} for ${parts(edit.donor_parts)} of ${refName(edit.donor)}`;
    case 'add': return `add ${parts(edit.donor_parts)} of ${refName(edit.donor)}`;
    case 'remove': return `remove ${parts(edit.parts)}`;
    case 'interpolate': return `interpolate ${parts(edit.parts)} toward ${refName(edit.target)} by ${edit.alpha}`;
    default: return edit.op;
  }
}

/** `#/edit?base=training:3`. */
export async function editorView(root, params) {
  const base = shapeRef(params.get('base'));
  if (!base) throw new Error('Open a shape from the Shapes page.');
  const state = {
    edits: [],
    undone: [],
    selection: [],
    parts: [],
    donor: null,
    donorSelection: [],
  };

  const canvas = el('canvas', { class: 'editor-canvas', id: 'editor-canvas' });
  const status = el('div', { class: 'stage-status', id: 'decode-status' }, 'decoding…');
  const stage = el('div', { class: 'stage' }, canvas, status);
  const partList = el('div', { class: 'part-list', id: 'part-list' });
  const selectionText = el('p', { id: 'selection' });
  const editList = el('ol', { class: 'edit-list', id: 'edit-list' });
  const linked = el('input', { type: 'checkbox', id: 'link-mirror', checked: true });
  const gizmoMode = el('select', { id: 'gizmo-mode' },
    ['move', 'rotate', 'scale'].map((m) => el('option', { value: m }, m)));
  const alpha = el('input', { type: 'range', id: 'alpha', min: 0, max: 1, step: 0.05, value: 0.5 });
  const donorCanvas = el('canvas', { class: 'donor-canvas', id: 'donor-canvas' });
  const donorStage = el('div', { class: 'stage donor-stage', hidden: true }, donorCanvas);
  const donorName = el('span', { id: 'donor-name', class: 'muted' }, 'none');
  const donorPicker = el('div', { class: 'donor-picker', id: 'donor-picker', hidden: true });
  const keepName = el('input', { id: 'keep-name', placeholder: 'save as (optional)', size: 18 });
  const kept = el('div', { id: 'kept' });
  const button = (id, label, onclick) => el('button', { id, type: 'button', onclick }, label);

  root.append(el('div', { class: 'editor' },
    el('div', {},
      el('h1', {}, `Editing ${refName(base)}`),
      stage,
      el('p', { class: 'muted' }, 'Drag to orbit, wheel to zoom. Click a part to select it, shift-click to add or remove one, shift-drag to select by box; drag an arrow of the gizmo to ',
        gizmoMode, ' the selection along (or about) its axis.'),
      el('h2', {}, 'Edits'), editList,
      el('div', {}, button('undo', 'Undo', () => undo()), ' ', button('redo', 'Redo', () => redo())),
      el('h2', {}, 'Keep'),
      el('p', { class: 'muted' }, 'Runs the edits at 256³ as a job; its recipe is the edit list written out, so it replays and has a lineage.'),
      el('div', {}, keepName, ' ', button('keep', 'Keep', () => keep())),
      kept),
    el('aside', { class: 'panel' },
      el('h2', {}, 'Parts'), partList, selectionText,
      el('label', {}, linked, ' mirror twins follow'),
      el('h2', {}, 'Move'),
      el('div', { class: 'fields' }, AXIS_NAMES.map((a) => el('label', {}, `${a} `, numberField(`move-${a}`, 0)))),
      button('apply-move', 'Move', () => transform('translate')),
      el('h2', {}, 'Rotate'),
      el('div', { class: 'fields' },
        el('label', {}, 'axis ', el('select', { id: 'rotate-axis' }, AXIS_NAMES.map((a) => el('option', { value: a }, a)))),
        el('label', {}, 'degrees ', numberField('rotate-degrees', 15, 1))),
      button('apply-rotate', 'Rotate', () => transform('rotate')),
      el('h2', {}, 'Scale'),
      el('div', { class: 'fields' }, AXIS_NAMES.map((a) => el('label', {}, `${a} `, numberField(`scale-${a}`, 1, 0.05)))),
      button('apply-scale', 'Scale', () => transform('scale')),
      el('h2', {}, 'Remove'),
      button('remove', 'Remove selected parts', () => structural({ op: 'remove', parts: chosen() })),
      el('h2', {}, 'Donor'),
      el('p', {}, 'Donor: ', donorName, ' ', button('choose-donor', 'Choose…', () => chooseDonor())),
      donorPicker, donorStage,
      el('div', {},
        button('swap', 'Swap selection for donor parts', () => structural({
          op: 'replace', parts: chosen(), donor: state.donor, donor_parts: [...state.donorSelection],
        })), ' ',
        button('add', 'Add donor parts', () => structural({ op: 'add', donor: state.donor, donor_parts: [...state.donorSelection] }))),
      el('h2', {}, 'Interpolate toward donor'),
      el('label', {}, alpha, ' ', el('span', { id: 'alpha-value' }, '0.5')),
      button('apply-interpolate', 'Interpolate', () => interpolate(true)))));

  const viewer = new Viewer(canvas);
  canvas.viewer = viewer;
  let donorViewer = null;
  let first = true;

  const twinOf = (p) => state.parts[p]?.twin ?? null;
  const follows = () => (linked.checked
    ? state.selection.map(twinOf).filter((t) => t !== null && !state.selection.includes(t))
    : []);
  /** The selection as an edit names it: with linked twins, one part of each pair. */
  const chosen = () => state.selection.filter((p, i) => {
    const t = twinOf(p);
    return !linked.checked || t === null || !state.selection.slice(0, i).includes(t);
  });
  const body = (edits = state.edits) => ({ base, edits });

  const decoder = new Decoder((mesh, parts, resolution, ms) => {
    if (parts) state.parts = parts;
    viewer.setMesh(mesh, { byPart: true, frame: first });
    first = false;
    canvas.dataset.resolution = String(resolution);
    canvas.dataset.version = String(Number(canvas.dataset.version ?? 0) + 1);
    status.textContent = `${resolution}³ · ${Math.round(ms)} ms · ${mesh.indices.length / 3} triangles`;
    refreshParts();
  }, (e, job) => {
    if (job.edit === null) {
      status.textContent = 'refused';
      toast(e.message, 'error');
    } else if (job.edit === state.edits.length - 1) {
      // The newest edit was refused: it goes, and the shape before it comes back.
      state.edits.pop();
      refreshEdits();
      decoder.want(body(), FINE);
      toast(e.message, 'error');
    }
  });

  const refreshParts = () => {
    partList.replaceChildren(...state.parts.map((p) => el('button', {
      type: 'button',
      class: `part ${state.selection.includes(p.index) ? 'selected' : ''} ${follows().includes(p.index) ? 'follows' : ''}`,
      dataset: { part: p.index },
      title: `centre (${p.center.map((c) => c.toFixed(2)).join(', ')})${p.twin !== null ? `, twin ${p.twin}` : ''}`,
      onclick: (e) => select(p.index, e.shiftKey),
    }, el('span', { class: 'swatch', style: { background: `rgb(${PART_COLORS[p.index % PART_COLORS.length].map((c) => Math.round(c * 255)).join(',')})` } }),
    `${p.index}${p.label ? ` ${p.label}` : ''}`)));
    const twins = follows();
    selectionText.textContent = state.selection.length
      ? `Selected: ${state.selection.join(', ')}${twins.length ? ` (twins ${twins.join(', ')} follow)` : ''}`
      : 'Nothing selected.';
    viewer.setStyle({ selected: new Set(state.selection), follows: new Set(twins) });
    const centers = state.selection.map((p) => state.parts[p]?.center).filter(Boolean);
    viewer.setGizmo(centers.length
      ? [0, 1, 2].map((k) => centers.reduce((s, c) => s + c[k], 0) / centers.length)
      : null);
  };

  const refreshEdits = () => {
    editList.replaceChildren(...state.edits.map((e, i) => el('li', { dataset: { edit: i } }, describe(e))));
    if (!state.edits.length) editList.append(el('li', { class: 'muted' }, 'No edits yet.'));
    document.getElementById('undo').disabled = !state.edits.length;
    document.getElementById('redo').disabled = !state.undone.length;
  };

  const select = (part, add) => {
    if (part < 0) {
      if (!add) state.selection = [];
    } else if (add) {
      state.selection = state.selection.includes(part)
        ? state.selection.filter((p) => p !== part)
        : [...state.selection, part];
    } else {
      state.selection = [part];
    }
    refreshParts();
  };

  const commit = (edit) => {
    state.edits.push(edit);
    state.undone = [];
    refreshEdits();
    decoder.want(body(), COARSE, state.edits.length - 1);
    decoder.want(body(), FINE, state.edits.length - 1);
  };

  // Edits that change which parts exist renumber them: the selection goes.
  const structural = (edit) => {
    if ((edit.op === 'replace' || edit.op === 'add') && !state.donor) return toast('Choose a donor first.', 'error');
    if (edit.donor_parts && !edit.donor_parts.length) return toast("Pick the donor's parts on its view first.", 'error');
    if (edit.parts && !edit.parts.length) return toast('Select parts first.', 'error');
    state.selection = [];
    commit(edit);
  };

  const transform = (op) => {
    const parts = chosen();
    if (!parts.length) return toast('Select parts first.', 'error');
    const mirror = linked.checked;
    if (op === 'translate') {
      commit({ op, parts, offset: AXIS_NAMES.map((a) => read(`move-${a}`)), mirror });
    } else if (op === 'rotate') {
      const k = AXIS_NAMES.indexOf(document.getElementById('rotate-axis').value);
      commit({ op, parts, axis: [0, 1, 2].map((j) => (j === k ? 1 : 0)), degrees: read('rotate-degrees'), mirror });
    } else {
      commit({ op, parts, factors: AXIS_NAMES.map((a) => read(`scale-${a}`) || 1), mirror });
    }
  };

  const interpolation = () => ({
    op: 'interpolate',
    target: state.donor,
    alpha: Number(alpha.value),
    parts: state.selection.length ? chosen() : null,
  });

  const interpolate = (apply) => {
    if (!state.donor) return toast('Choose a donor to interpolate toward.', 'error');
    if (apply) commit(interpolation());
    else decoder.want(body([...state.edits, interpolation()]), COARSE);
  };

  // Undoing or redoing an edit that renumbers parts drops the selection; a transform keeps it.
  const step = (from, to) => {
    if (!from.length) return;
    const edit = from.pop();
    to.push(edit);
    if (['replace', 'add', 'remove'].includes(edit.op)) state.selection = [];
    refreshEdits();
    refreshParts();
    decoder.want(body(), FINE);
  };
  const undo = () => step(state.edits, state.undone);
  const redo = () => step(state.undone, state.edits);

  const keep = async () => {
    kept.replaceChildren(el('p', { class: 'muted' }, 'Submitting…'));
    try {
      const save = keepName.value.trim();
      const job = await (await request('POST', '/studio/keep', { ...body(), ...(save ? { save_as: save } : {}) })).json();
      kept.replaceChildren(
        el('p', {}, 'Kept as ', el('a', { href: `#/jobs/${job.id}`, id: 'kept-job' }, `job #${job.id}`),
          ' · the recipe: ', recipeButtons(job.recipe_text, job.recipe_name)),
        el('pre', { class: 'recipe', id: 'kept-recipe' }, job.recipe_text));
    } catch (e) {
      kept.replaceChildren(el('p', { class: 'error' }, e.message));
    }
  };

  const showDonor = async (ref) => {
    state.donor = ref;
    state.donorSelection = [];
    donorName.textContent = refName(ref);
    donorName.dataset.shape = refText(ref);
    donorPicker.hidden = true;
    donorStage.hidden = false;
    donorViewer ??= new Viewer(donorCanvas);
    donorCanvas.viewer = donorViewer;
    donorViewer.onClick = (part, e) => {
      if (part < 0) state.donorSelection = e.shiftKey ? state.donorSelection : [];
      else if (e.shiftKey) state.donorSelection = state.donorSelection.includes(part) ? state.donorSelection.filter((p) => p !== part) : [...state.donorSelection, part];
      else state.donorSelection = [part];
      donorViewer.setStyle({ selected: new Set(state.donorSelection) });
      donorCanvas.dataset.selected = state.donorSelection.join(',');
    };
    const response = await request('POST', '/studio/preview', { base: ref, edits: [], resolution: COARSE });
    donorViewer.setMesh(parseGlb(await response.arrayBuffer()), { byPart: true });
    donorCanvas.dataset.version = String(Number(donorCanvas.dataset.version ?? 0) + 1);
  };

  const chooseDonor = () => {
    donorPicker.hidden = !donorPicker.hidden;
    if (!donorPicker.hidden && !donorPicker.childElementCount) {
      shapeGrid(donorPicker, (ref) => showDonor(ref).catch((e) => toast(e.message, 'error')))
        .catch((e) => toast(e.message, 'error'));
    }
  };

  viewer.onClick = (part, e) => select(part, e.shiftKey);
  viewer.onBox = (parts) => {
    state.selection = [...new Set([...state.selection, ...parts])];
    refreshParts();
  };
  viewer.onHover = (part) => {
    if (part !== viewer.style.hovered) viewer.setStyle({ hovered: part });
  };
  // The gizmo's arrows move along their axis, turn about it (a full arrow's drag is 90
  // degrees) or stretch along it (a full arrow's drag doubles), as the mode says.
  viewer.onGizmo = (axis, amount, done) => {
    const parts = chosen();
    if (!parts.length) return;
    const mode = gizmoMode.value;
    const along = amount / viewer.gizmoLength();
    const unit = [0, 1, 2].map((k) => (k === axis ? 1 : 0));
    const mirror = linked.checked;
    const edit = mode === 'rotate'
      ? { op: 'rotate', parts, axis: unit, degrees: +(along * 90).toFixed(2), mirror }
      : mode === 'scale'
        ? { op: 'scale', parts, factors: unit.map((u) => (u ? +Math.max(0.05, 1 + along).toFixed(4) : 1)), mirror }
        : { op: 'translate', parts, offset: unit.map((u) => +(u * amount).toFixed(4)), mirror };
    if (done) commit(edit);
    else decoder.want(body([...state.edits, edit]), COARSE);
  };
  linked.addEventListener('change', refreshParts);
  alpha.addEventListener('input', () => {
    document.getElementById('alpha-value').textContent = alpha.value;
    if (state.donor) interpolate(false);
  });
  const keys = (e) => {
    if (!(e.ctrlKey || e.metaKey) || e.target.matches('input, textarea')) return;
    if (e.key === 'z' && !e.shiftKey) { e.preventDefault(); undo(); }
    if ((e.key === 'z' && e.shiftKey) || e.key === 'y') { e.preventDefault(); redo(); }
  };
  document.addEventListener('keydown', keys);

  refreshEdits();
  decoder.want(body(), COARSE);
  decoder.want(body(), FINE);
  return () => {
    document.removeEventListener('keydown', keys);
    viewer.dispose();
    donorViewer?.dispose();
  };
}
