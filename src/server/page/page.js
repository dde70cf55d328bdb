// lensfit's page: fit a dropped mesh through the HTTP API, show its lenses, their domains,
// a glass render of it, and offer the glTF with the fitted thickness.

/** The refraction models of `POST /v1/render`, in the selector's order (first: default). */
const MODELS = [
  ['exact-lens', 'Exact lens'],
  ['paraxial-lens', 'Paraxial lens'],
  ['single-interface', 'Single interface'],
  ['kay-greenberg', 'Kay–Greenberg'],
  ['ray-traced', 'Ray traced'],
  ['none', 'None (no refraction)'],
  ['auto', 'Auto (the cheapest within a pixel)'],
];

/** What `auto` chose, from the `x-lensfit-auto` header of a render: one line. */
function autoSummary(header) {
  let a;
  try {
    a = JSON.parse(header);
  } catch {
    return '';
  }
  const chosen = (a.domains || []).map((d) => `${d.model}${d.sheets ? ' (cap sheets)' : ''}`);
  const share = typeof a.traced_share === 'number' ? `; ${(100 * a.traced_share).toFixed(1)}% of the glass samples traced exactly` : '';
  return `Auto chose ${chosen.join(', ') || 'nothing'} within ${Number(a.budget_deg).toFixed(3)}°${share}.`;
}

/** Size of the preview and the render, in pixels. */
const WIDTH = 480;
const HEIGHT = 360;
const FOV_Y_DEG = 30;

/** Content types the API reads, by file extension; anything else is sniffed. */
const TYPES = { obj: 'model/obj', ply: 'model/ply', gltf: 'model/gltf+json', glb: 'model/gltf-binary' };

const $ = (id) => document.getElementById(id);
const el = {
  form: $('fit-form'), drop: $('drop'), file: $('file'), refit: $('refit'),
  ior: $('ior'), tolerance: $('tolerance'), maxDomains: $('max_domains'),
  error: $('error'), status: $('status'), results: $('results'), fileName: $('file-name'),
  meshLine: $('mesh-line'), budget: $('budget'), rows: document.querySelector('#lens-table tbody'),
  download: $('download'), preview: $('preview'), render: $('render'), model: $('model'),
};

/** The mesh being shown: its file, the query it was fitted with, the fit and its GLB. */
let current = null;
/** Bumped by every new fit or render, so a late answer to an older one is dropped. */
let generation = 0;
const objectUrls = new Set();

/** An API failure with the message to show. */
class ApiError extends Error {}

for (const [value, label] of MODELS) el.model.add(new Option(label, value));

function showError(message) {
  el.error.textContent = message;
  el.error.hidden = false;
}
function clearError() {
  el.error.textContent = '';
  el.error.hidden = true;
}
function setStatus(text) {
  el.status.textContent = text;
}

/** The fit query from the inputs: blank ones are left to the server's defaults. */
function fitQuery() {
  const q = new URLSearchParams();
  for (const [name, input] of [['ior', el.ior], ['tolerance', el.tolerance], ['max_domains', el.maxDomains]]) {
    const v = input.value.trim();
    if (v !== '') q.set(name, v);
  }
  return q;
}

/** `fetch` with the API's errors (`{"error": {"message"}}`) and network failures as ApiError. */
async function api(path, init) {
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    throw new ApiError(`Could not reach the lensfit server (${e.message}). Is it still running?`);
  }
  if (res.ok) return res;
  let message = `${res.status} ${res.statusText}`;
  const text = await res.text().catch(() => '');
  try {
    const body = JSON.parse(text);
    if (body?.error?.message) message = body.error.message;
  } catch {
    if (text.trim()) message = text.trim();
  }
  const retry = res.headers.get('retry-after');
  throw new ApiError(`The server answered ${res.status}: ${message}${retry ? ` (retry in ${retry} s)` : ''}`);
}

function lenses(mesh, query, extra = {}) {
  const q = new URLSearchParams(query);
  for (const [k, v] of Object.entries(extra)) q.set(k, String(v));
  return api(`/v1/lenses?${q}`, {
    method: 'POST',
    headers: { 'content-type': mesh.type },
    body: mesh.bytes,
  });
}

function objectUrl(blob) {
  const url = URL.createObjectURL(blob);
  objectUrls.add(url);
  return url;
}
function releaseUrls() {
  for (const url of objectUrls) URL.revokeObjectURL(url);
  objectUrls.clear();
}

/** A number as the table shows it: four significant digits, `—` when absent. */
function num(x) {
  if (x === null || x === undefined) return '—';
  if (typeof x !== 'number') return String(x);
  if (Math.abs(x) < 1e-12) return '0';
  return String(Number(x.toPrecision(4)));
}

function cell(row, text, attrs = {}) {
  const td = row.insertCell();
  td.textContent = text;
  for (const [k, v] of Object.entries(attrs)) td.setAttribute(k, v);
  return td;
}

function showFit(fit) {
  el.rows.replaceChildren();
  for (const d of fit.domains) {
    const lens = d.lens ?? {};
    const row = el.rows.insertRow();
    row.dataset.id = String(d.id);
    row.dataset.thickness = String(lens.thickness);
    row.dataset.meetsBudget = String(d.meets_budget);
    const th = document.createElement('th');
    th.scope = 'row';
    th.textContent = String(d.id);
    row.append(th);
    cell(row, d.kind);
    cell(row, String(d.triangles));
    cell(row, num(lens.rho1));
    cell(row, num(lens.rho2));
    cell(row, num(lens.thickness));
    cell(row, num(lens.aperture));
    if (lens.focal_length === null) cell(row, '∞', { title: 'afocal: parallel light leaves parallel' });
    else cell(row, num(lens.focal_length));
    const ok = d.meets_budget === true;
    cell(row, ok ? '✓' : '✗', { class: ok ? 'ok' : 'bad', 'aria-label': ok ? 'yes' : 'no' });
  }
  const m = fit.mesh;
  el.meshLine.textContent =
    `${m.vertices} vertices, ${m.triangles} triangles, ${m.watertight ? 'watertight' : 'not watertight'}; ` +
    `index of refraction ${num(fit.ior)}.`;
  const b = fit.budget ?? {};
  const n = fit.domains.length;
  const outside = fit.domains.filter((d) => d.meets_budget !== true).length;
  const parts = [];
  if (b.tolerance != null) parts.push(`tolerance ${num(b.tolerance)} rad`);
  if (b.geometric_tolerance != null) parts.push(`geometric tolerance ${num(b.geometric_tolerance)}`);
  if (b.max_domains != null) parts.push(`at most ${b.max_domains} domains`);
  const budget = parts.length ? `Budget: ${parts.join(', ')}.` : 'One lens, no budget.';
  const verdict = fit.meets_budget
    ? `${n} ${n === 1 ? 'domain' : 'domains'}, all within it ✓`
    : `${n} ${n === 1 ? 'domain' : 'domains'}, ${outside} outside it ✗`;
  el.budget.textContent = `${budget} ${verdict}${fit.limited ? ' (stopped at the domain limit)' : ''}`;
  el.budget.className = fit.meets_budget ? 'ok' : 'bad';
}

/** A camera in front of the mesh (+z, a little above) that frames `bounds`. */
function camera(bounds) {
  const c = [0, 1, 2].map((i) => (bounds.min[i] + bounds.max[i]) / 2);
  const r = Math.hypot(...[0, 1, 2].map((i) => bounds.max[i] - bounds.min[i])) / 2 || 1;
  const dist = (r / Math.sin((FOV_Y_DEG / 2) * (Math.PI / 180))) * 1.05;
  const dir = [0, 0.2, 1];
  const len = Math.hypot(...dir);
  return {
    position: c.map((v, i) => v + (dir[i] / len) * dist),
    look_at: c,
    up: [0, 1, 0],
    fov_y_deg: FOV_Y_DEG,
    width: WIDTH,
    height: HEIGHT,
  };
}

function base64(blob) {
  return new Promise((resolve, reject) => {
    const reader = new FileReader();
    reader.onload = () => resolve(String(reader.result).split(',', 2)[1]);
    reader.onerror = () => reject(reader.error);
    reader.readAsDataURL(blob);
  });
}

async function render(gen) {
  const { fit, glbBase64, query } = current;
  const mesh = { gltf_base64: glbBase64 };
  const domains = {};
  if (query.has('tolerance')) domains.tolerance = Number(query.get('tolerance'));
  if (query.has('max_domains')) domains.max_domains = Number(query.get('max_domains'));
  if (Object.keys(domains).length) mesh.domains = domains;
  const scene = {
    camera: camera(fit.mesh.bounds),
    environment: { kind: 'grid' },
    objects: [{ shape: { mesh }, material: { glass: { ior: fit.ior } } }],
    refraction: el.model.value,
    fresnel: false,
  };
  el.render.removeAttribute('src');
  el.render.dataset.model = el.model.value;
  setStatus(`Rendering (${el.model.selectedOptions[0].text}) …`);
  const res = await api('/v1/render', {
    method: 'POST',
    headers: { 'content-type': 'application/json' },
    body: JSON.stringify(scene),
  });
  const png = await res.blob();
  if (gen !== generation) return;
  el.render.src = objectUrl(png);
  const auto = res.headers.get('x-lensfit-auto');
  setStatus(auto ? autoSummary(auto) : '');
}

async function fit(file) {
  const gen = ++generation;
  clearError();
  releaseUrls();
  el.refit.disabled = false;
  el.download.setAttribute('aria-disabled', 'true');
  el.download.removeAttribute('href');
  for (const img of [el.preview, el.render]) img.removeAttribute('src');
  const ext = file.name.split('.').pop().toLowerCase();
  const mesh = {
    file,
    bytes: await file.arrayBuffer(),
    type: TYPES[ext] ?? 'application/octet-stream',
    query: fitQuery(),
  };
  if (gen !== generation) return;
  current = mesh;
  el.fileName.textContent = file.name;
  setStatus(`Fitting ${file.name} …`);
  try {
    const res = await lenses(mesh, mesh.query);
    const json = await res.json();
    if (gen !== generation) return;
    mesh.fit = json;
    showFit(json);
    el.results.hidden = false;
    setStatus('Drawing the domains and writing the glTF …');
    const [preview, glb] = await Promise.all([
      lenses(mesh, mesh.query, { output: 'preview', width: WIDTH, height: HEIGHT }).then((r) => r.blob()),
      // A glTF file without a transmissive material has no thickness to write: the fit
      // stands, and the render takes the file as it is.
      lenses(mesh, mesh.query, { output: 'gltf' }).then((r) => r.blob(), (e) => e),
    ]);
    if (gen !== generation) return;
    el.preview.src = objectUrl(preview);
    if (glb instanceof Error) {
      const gltf = mesh.type === TYPES.gltf || mesh.type === TYPES.glb;
      if (!gltf || !(glb instanceof ApiError)) throw glb;
      showError(`No glTF with the fitted thickness: ${glb.message}. The render shows the file as it is.`);
      mesh.glbBase64 = await base64(new Blob([mesh.bytes]));
    } else {
      const stem = file.name.replace(/\.[^.]*$/, '') || 'mesh';
      el.download.href = objectUrl(glb);
      el.download.download = `${stem}.lensfit.glb`;
      el.download.setAttribute('aria-disabled', 'false');
      mesh.glbBase64 = await base64(glb);
    }
    await render(gen);
  } catch (e) {
    if (gen !== generation) return;
    setStatus('');
    if (!mesh.fit) el.results.hidden = true;
    showError(e instanceof ApiError ? e.message : `Something went wrong: ${e.message}`);
  }
}

el.file.addEventListener('change', () => {
  if (el.file.files.length) fit(el.file.files[0]);
});
el.form.addEventListener('submit', (e) => {
  e.preventDefault();
  if (current) fit(current.file);
});
for (const input of [el.ior, el.tolerance, el.maxDomains]) {
  input.addEventListener('change', () => {
    if (current && input.checkValidity()) fit(current.file);
  });
}
el.model.addEventListener('change', () => {
  if (!current?.glbBase64) return;
  const gen = ++generation;
  clearError();
  render(gen).catch((e) => {
    if (gen !== generation) return;
    setStatus('');
    showError(e instanceof ApiError ? e.message : `Something went wrong: ${e.message}`);
  });
});

// Dropping anywhere on the page must not open the file in the tab.
for (const type of ['dragover', 'drop']) window.addEventListener(type, (e) => e.preventDefault());
el.drop.addEventListener('dragover', (e) => {
  e.preventDefault();
  el.drop.dataset.state = 'over';
});
el.drop.addEventListener('dragleave', () => {
  el.drop.dataset.state = 'idle';
});
el.drop.addEventListener('drop', (e) => {
  e.preventDefault();
  el.drop.dataset.state = 'idle';
  const file = e.dataTransfer?.files?.[0];
  if (file) fit(file);
});
