// Checks lensfit's web page in headless Chromium against the live API:
//
//   node tests/web/page_test.mjs --url http://127.0.0.1:PORT --fixture MESH --shot OUT.png
//
// It opens URL/, uploads MESH through the file input, and checks the lens table against
// its own POST of the same bytes with the same query to URL/v1/lenses (row count, ids,
// thickness, meets_budget), that the domain preview and the render load, that the download
// is a GLB named <stem>.lensfit.glb, that the model selector offers the six refraction
// models and renders again with another; it saves a full-page screenshot to OUT.png; then it
// drops a file that is no mesh on the drop zone and checks the error box shows the API's
// own message.
// Prints one JSON line; exits 1 with "FAIL: …" on stderr at the first failed check.

import { readFile } from 'node:fs/promises';
import path from 'node:path';
import { fail, launch, parseArgs } from './browser.mjs';

const args = parseArgs(process.argv.slice(2), ['url', 'fixture', 'shot', 'timeout']);
for (const need of ['url', 'fixture', 'shot']) if (!args[need]) fail(`--${need} is required`);
const base = args.url.replace(/\/+$/, '');
const timeout = Number(args.timeout ?? 180) * 1000;
const fixture = await readFile(args.fixture);
const GARBAGE = Buffer.from('\u0000\u0001lensfit reads no mesh here\u00ff\u00fe\n'.repeat(4), 'latin1');

function check(ok, message) {
  if (!ok) fail(message);
}

/** The page's own POSTs to /v1/lenses without `output` (the fits), newest last. */
const fits = [];
const browser = await launch({ width: 1100, height: 900 });
let report;
try {
  const page = await browser.context.newPage();
  const problems = [];
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  page.on('request', (r) => {
    const u = new URL(r.url());
    if (r.method() === 'POST' && u.pathname === '/v1/lenses' && !u.searchParams.has('output')) {
      fits.push({ search: u.search, type: r.headers()['content-type'] });
    }
  });

  const res = await page.goto(`${base}/`);
  check(res?.ok(), `GET ${base}/ answered ${res?.status()}: this server does not serve the page`);
  check(await page.locator('#file').count() === 1, 'the page has no #file input');

  // --- a real mesh ------------------------------------------------------------------
  await page.setInputFiles('#file', args.fixture);
  await page.waitForSelector('#lens-table tbody tr, #error:not([hidden])', { timeout });
  if (await page.locator('#error').isVisible()) {
    fail(`the page showed an error for ${args.fixture}: ${await page.locator('#error').textContent()}`);
  }
  check(fits.length === 1, `expected one fit request from the page, saw ${fits.length}`);
  const { search, type } = fits[0];
  const api = await fetch(`${base}/v1/lenses${search}`, {
    method: 'POST',
    headers: { 'content-type': type },
    body: fixture,
  });
  check(api.ok, `POST /v1/lenses${search} answered ${api.status}: ${await api.clone().text()}`);
  const json = await api.json();
  const rows = await page.$$eval('#lens-table tbody tr', (trs) =>
    trs.map((tr) => ({
      id: tr.dataset.id,
      thickness: tr.dataset.thickness,
      meets: tr.dataset.meetsBudget,
      cells: [...tr.children].map((c) => c.textContent.trim()),
    })),
  );
  const heads = await page.$$eval('#lens-table thead th', (ths) => ths.map((t) => t.textContent.trim()));
  const col = (name) => heads.findIndex((h) => h.toLowerCase().startsWith(name));
  const [cThick, cMeets] = [col('thickness'), col('meets')];
  check(cThick >= 0 && cMeets >= 0, `the table lacks a Thickness or Meets budget column: ${heads}`);
  check(rows.length === json.domains.length,
    `the table has ${rows.length} rows, the API fitted ${json.domains.length} domains`);
  json.domains.forEach((d, i) => {
    const r = rows[i];
    check(r.id === String(d.id) && r.cells[0] === String(d.id), `row ${i}: id ${r.id}/${r.cells[0]}, API ${d.id}`);
    const t = d.lens.thickness;
    check(Number(r.thickness) === t, `row ${i}: data-thickness ${r.thickness}, API ${t}`);
    const shown = Number(r.cells[cThick]);
    check(Math.abs(shown - t) <= 1e-3 * Math.max(Math.abs(t), 1e-9) || (t === 0 && shown === 0),
      `row ${i}: thickness shown ${r.cells[cThick]}, API ${t}`);
    check(r.meets === String(d.meets_budget), `row ${i}: data-meets-budget ${r.meets}, API ${d.meets_budget}`);
    check(r.cells[cMeets] === (d.meets_budget ? '✓' : '✗'), `row ${i}: meets budget shown ${r.cells[cMeets]}`);
  });
  const budget = (await page.locator('#budget').textContent()).trim();
  check(budget.includes(json.meets_budget ? '✓' : '✗'), `the budget line "${budget}" does not say ${json.meets_budget}`);

  const loaded = async (sel) => {
    await page.waitForFunction(
      (s) => {
        const img = document.querySelector(s);
        const err = document.querySelector('#error');
        return (img?.complete && img.naturalWidth > 0 && img.src) || (err && !err.hidden);
      },
      sel, { timeout },
    );
    if (await page.locator('#error').isVisible()) {
      fail(`waiting for ${sel}, the page showed an error: ${await page.locator('#error').textContent()}`);
    }
    return page.$eval(sel, (img) => [img.naturalWidth, img.naturalHeight]);
  };
  const preview = await loaded('#preview');
  const render = await loaded('#render');
  // Every refraction model is offered; switching renders again with the one chosen.
  const models = await page.$$eval('#model option', (os) => os.map((o) => o.value));
  const want = ['none', 'kay-greenberg', 'single-interface', 'paraxial-lens', 'exact-lens', 'ray-traced', 'auto'];
  check(want.every((m) => models.includes(m)), `the model selector offers ${models}, want ${want}`);
  // `auto` renders too, and the status line says what it chose (its response header).
  await page.selectOption('#model', 'auto');
  await page.waitForFunction(
    () => {
      const status = document.querySelector('#status');
      const err = document.querySelector('#error');
      return (status && status.textContent.startsWith('Auto chose')) || (err && !err.hidden);
    },
    null, { timeout },
  );
  if (await page.locator('#error').isVisible()) {
    fail(`after choosing auto the page showed an error: ${await page.locator('#error').textContent()}`);
  }
  const said = await page.$eval('#status', (s) => s.textContent);
  check(/Auto chose (exact-lens|paraxial-lens|single-interface|none|ray-traced)/.test(said), `auto's status line: ${said}`);
  const first = await page.$eval('#render', (img) => img.src);
  await page.selectOption('#model', 'paraxial-lens');
  await page.waitForFunction(
    (old) => {
      const img = document.querySelector('#render');
      const err = document.querySelector('#error');
      return (img.dataset.model === 'paraxial-lens' && img.src && img.src !== old && img.complete &&
        img.naturalWidth > 0) || (err && !err.hidden);
    },
    first, { timeout },
  );
  if (await page.locator('#error').isVisible()) {
    fail(`after choosing paraxial-lens the page showed an error: ${await page.locator('#error').textContent()}`);
  }
  await page.selectOption('#model', models[0]);
  await loaded('#render');
  const download = await page.$eval('#download', async (a) => {
    const bytes = new Uint8Array(await (await fetch(a.href)).arrayBuffer());
    return { name: a.download, magic: String.fromCharCode(...bytes.slice(0, 4)), bytes: bytes.length };
  });
  const stem = path.basename(args.fixture).replace(/\.[^.]*$/, '');
  check(download.name === `${stem}.lensfit.glb`, `the download is named ${download.name}`);
  check(download.magic === 'glTF', `the download is not a GLB (starts ${JSON.stringify(download.magic)})`);
  await page.screenshot({ path: args.shot, fullPage: true });

  // --- a file that is no mesh ---------------------------------------------------------
  const badType = 'application/octet-stream';
  const bad = await fetch(`${base}/v1/lenses${search}`, {
    method: 'POST', headers: { 'content-type': badType }, body: GARBAGE,
  });
  check(!bad.ok, `the API accepted the garbage file (${bad.status})`);
  const message = (await bad.json())?.error?.message;
  check(typeof message === 'string' && message.length > 0, 'the API sent no error.message');
  // Dropped on the drop zone this time, as a person drags a file there.
  const dropped = await page.evaluateHandle(({ b64, type }) => {
    const dt = new DataTransfer();
    const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
    dt.items.add(new File([bytes], 'garbage.bin', { type }));
    return dt;
  }, { b64: GARBAGE.toString('base64'), type: badType });
  await page.dispatchEvent('#drop', 'drop', { dataTransfer: dropped });
  await page.waitForSelector('#error:not([hidden])', { timeout });
  const shown = (await page.locator('#error').textContent()).trim();
  check(shown.includes(message), `#error says "${shown}", the API said "${message}"`);
  check(!(await page.locator('#lens-table').isVisible()), 'the old lens table is still shown after the error');
  check(problems.length === 0, problems.join('; '));

  report = {
    url: base, fixture: args.fixture, query: search, domains: json.domains.length,
    thickness: json.domains.map((d) => d.lens.thickness), meets_budget: json.meets_budget,
    preview, render, download, error_message: message, screenshot: args.shot,
  };
} finally {
  await browser.close();
}
console.log(JSON.stringify(report));
