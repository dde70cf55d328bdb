// Headless Chromium for the web tests: Debian's build (or $LENSFIT_CHROMIUM), a fresh empty
// profile each launch, no network of its own, WebGL in software (SwiftShader), and a
// loopback static server for the files a test page loads.

import { mkdtemp, readFile, rm, stat } from 'node:fs/promises';
import { createServer } from 'node:http';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { chromium } from 'playwright-core';

export const CHROMIUM = process.env.LENSFIT_CHROMIUM || '/usr/bin/chromium';

const ARGS = [
  '--headless',
  '--no-sandbox',
  '--disable-gpu',
  '--disable-quic',
  '--no-first-run',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
  // WebGL 2 on the CPU: ANGLE over SwiftShader, allowed although it is "unsafe".
  '--use-angle=swiftshader',
  '--enable-unsafe-swiftshader',
  '--ignore-gpu-blocklist',
];

/**
 * Launches Chromium with a new empty user-data-dir; `close()` ends it and removes the
 * profile. `context` is the browser context (its pages share the profile).
 */
export async function launch({ width = 1024, height = 768 } = {}) {
  const profile = await mkdtemp(path.join(tmpdir(), 'lensfit-chromium-'));
  let context;
  try {
    context = await chromium.launchPersistentContext(profile, {
      executablePath: CHROMIUM,
      headless: true,
      args: ARGS,
      viewport: { width, height },
      deviceScaleFactor: 1,
      timeout: 60_000,
    });
  } catch (e) {
    await rm(profile, { recursive: true, force: true });
    throw e;
  }
  return {
    context,
    async close() {
      await context.close().catch(() => {});
      await rm(profile, { recursive: true, force: true });
    },
  };
}

const TYPES = {
  '.html': 'text/html; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8',
  '.json': 'application/json',
  '.gltf': 'model/gltf+json',
  '.glb': 'model/gltf-binary',
  '.bin': 'application/octet-stream',
  '.png': 'image/png',
  '.jpg': 'image/jpeg',
  '.jpeg': 'image/jpeg',
  '.ktx2': 'image/ktx2',
  '.webp': 'image/webp',
};

/**
 * A static server on 127.0.0.1 (ephemeral port): `mounts` maps a URL prefix ("/three/")
 * to a folder, `pages` maps an exact path to `[contentType, body]`. Nothing outside the
 * mounted folders is served. Resolves to `{ url, close() }`.
 */
export async function serve({ mounts = {}, pages = {} }) {
  const server = createServer(async (req, res) => {
    const url = new URL(req.url, 'http://localhost');
    const pathname = decodeURIComponent(url.pathname);
    if (pages[pathname]) {
      const [type, body] = pages[pathname];
      res.writeHead(200, { 'content-type': type, 'cache-control': 'no-store' });
      res.end(body);
      return;
    }
    for (const [prefix, dir] of Object.entries(mounts)) {
      if (!pathname.startsWith(prefix)) continue;
      const root = path.resolve(dir);
      const file = path.resolve(root, '.' + pathname.slice(prefix.length - 1));
      if (file !== root && !file.startsWith(root + path.sep)) break;
      try {
        if (!(await stat(file)).isFile()) break;
        const body = await readFile(file);
        const type = TYPES[path.extname(file).toLowerCase()] ?? 'application/octet-stream';
        res.writeHead(200, { 'content-type': type, 'cache-control': 'no-store' });
        res.end(body);
        return;
      } catch {
        break;
      }
    }
    res.writeHead(404, { 'content-type': 'text/plain' });
    res.end('not found\n');
  });
  await new Promise((resolve, reject) => {
    server.once('error', reject);
    server.listen(0, '127.0.0.1', resolve);
  });
  const { port } = server.address();
  return {
    url: `http://127.0.0.1:${port}`,
    close: () => new Promise((resolve) => server.close(resolve)),
  };
}

/** Prints `message` to stderr and exits 1 (the tests read the message). */
export function fail(message) {
  console.error(`FAIL: ${message}`);
  process.exit(1);
}

/** `--name value` pairs of argv as an object (each name given once). */
export function parseArgs(argv, names) {
  const out = {};
  for (let i = 0; i < argv.length; i += 2) {
    const name = argv[i]?.replace(/^--/, '');
    if (!names.includes(name) || argv[i + 1] === undefined) {
      fail(`unknown or incomplete argument ${argv[i]} (expected ${names.map((n) => '--' + n).join(' ')})`);
    }
    out[name] = argv[i + 1];
  }
  return out;
}
