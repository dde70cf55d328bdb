// Renders two glTF files with three.js in headless Chromium (WebGL in SwiftShader) with
// the same camera, lights and a checkered backdrop, and measures where they differ:
//
//   node tests/web/three_shot.mjs --before A.glb --after B.glb --out DIR
//        [--size 384x288] [--threshold 4] [--dilate 3]
//
// Writes DIR/before.png, after.png, mask.png (the transmissive meshes' silhouette, white),
// diff.png (|after - before| × 4) and prints one JSON line:
//   {"changed_fraction": share of mask pixels whose largest channel difference exceeds
//    `threshold` (of 255), "inside_mean", "outside_max", "outside_mean" (differences in
//    levels of 255 outside the mask grown by `dilate` pixels), "mask_pixels", …}
// The materials are the loader's own (MeshPhysicalMaterial with transmission, thickness,
// ior as the files say). Nothing animates: one frame each at pixel ratio 1.

import { mkdir, writeFile } from 'node:fs/promises';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { fail, launch, parseArgs, serve } from './browser.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const args = parseArgs(process.argv.slice(2), ['before', 'after', 'out', 'size', 'threshold', 'dilate']);
for (const need of ['before', 'after', 'out']) if (!args[need]) fail(`--${need} is required`);
const [width, height] = (args.size ?? '384x288').split('x').map(Number);
if (!(width > 0 && height > 0)) fail(`--size ${args.size}: expected WxH`);
const threshold = Number(args.threshold ?? 4);
const dilate = Number(args.dilate ?? 3);

const PAGE = `<!doctype html>
<meta charset="utf-8">
<link rel="icon" href="data:,">
<style>html,body{margin:0;background:#000}canvas{display:block}</style>
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
  "three/addons/": "/three/examples/jsm/"}}</script>
<canvas id="c"></canvas>
<script type="module">
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

function checker() {
  // 512² texels: 16 × 16 squares with a thin coloured line every fourth one, so a
  // refracted backdrop shows shifted edges and colours.
  const n = 512, cell = 32, data = new Uint8Array(n * n * 4);
  for (let y = 0; y < n; y++) for (let x = 0; x < n; x++) {
    const i = 4 * (y * n + x);
    const dark = ((x / cell | 0) + (y / cell | 0)) % 2 === 0;
    let c = dark ? [40, 44, 52] : [225, 220, 205];
    if (x % (4 * cell) < 3) c = [220, 40, 40];
    if (y % (4 * cell) < 3) c = [30, 120, 230];
    data.set([...c, 255], i);
  }
  const t = new THREE.DataTexture(data, n, n, THREE.RGBAFormat);
  t.colorSpace = THREE.SRGBColorSpace;
  t.magFilter = THREE.NearestFilter;
  t.needsUpdate = true;
  return t;
}

function transmissive(m) { return (m.transmission ?? 0) > 0; }

window.shoot = async ({ before, after, width, height }) => {
  const canvas = document.getElementById('c');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, alpha: false,
    preserveDrawingBuffer: true, powerPreference: 'default' });
  renderer.setPixelRatio(1);
  renderer.setSize(width, height, false);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  const gl = renderer.getContext();
  const dbg = gl.getExtension('WEBGL_debug_renderer_info');
  const glRenderer = dbg ? gl.getParameter(dbg.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);

  const loader = new GLTFLoader();
  const models = {};
  for (const [k, url] of Object.entries({ before, after })) models[k] = (await loader.loadAsync(url)).scene;

  const box = new THREE.Box3().setFromObject(models.before).union(new THREE.Box3().setFromObject(models.after));
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const r = Math.max(sphere.radius, 1e-6), c = sphere.center;
  const fov = 30, half = THREE.MathUtils.degToRad(fov / 2);
  // Frame the box's front face (x, y extent) with a 10% margin, from in front of it.
  const size = box.getSize(new THREE.Vector3());
  const fit = Math.max(size.y / 2, size.x / 2 / (width / height)) / Math.tan(half);
  const dist = Math.max(fit * 1.1 + size.z / 2, 1e-6);
  const camera = new THREE.PerspectiveCamera(fov, width / height, dist / 100, dist * 10);
  camera.position.set(c.x, c.y, c.z + dist);
  camera.lookAt(c);

  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x000000);
  scene.add(new THREE.AmbientLight(0xffffff, 0.8));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(c.x + r, c.y + 2 * r, c.z + 3 * r);
  scene.add(sun);
  const back = dist + 1.5 * r;
  const h = 2 * back * Math.tan(half) * 1.1;
  const backdrop = new THREE.Mesh(new THREE.PlaneGeometry(h * (width / height), h),
    new THREE.MeshBasicMaterial({ map: checker() }));
  backdrop.position.set(c.x, c.y, c.z - 1.5 * r);
  scene.add(backdrop);

  const scratch = document.createElement('canvas');
  scratch.width = width; scratch.height = height;
  const ctx = scratch.getContext('2d', { willReadFrequently: true });
  const grab = () => {
    renderer.render(scene, camera);
    ctx.drawImage(canvas, 0, 0);
    return { png: scratch.toDataURL('image/png'), px: ctx.getImageData(0, 0, width, height).data };
  };

  const frames = {};
  let transmissiveMeshes = 0;
  const white = new THREE.MeshBasicMaterial({ color: 0xffffff, side: THREE.DoubleSide });
  const black = new THREE.MeshBasicMaterial({ color: 0x000000, side: THREE.DoubleSide });
  const mask = new Uint8Array(width * height);
  for (const k of ['before', 'after']) {
    scene.add(models[k]);
    frames[k] = grab();
    if (k === 'before') {
      const again = grab().px;
      frames.repeatMax = frames.before.px.reduce((m, v, i) => Math.max(m, Math.abs(v - again[i])), 0);
    }
    // The silhouette: transmissive meshes white, everything else black (still occluding).
    const saved = [];
    models[k].traverse((o) => {
      if (!o.isMesh) return;
      const mats = Array.isArray(o.material) ? o.material : [o.material];
      const t = mats.some(transmissive);
      if (t && k === 'after') transmissiveMeshes++;
      saved.push([o, o.material]);
      o.material = t ? white : black;
    });
    backdrop.visible = false;
    const m = grab().px;
    for (let i = 0; i < width * height; i++) if (m[4 * i] > 127) mask[i] = 1;
    for (const [o, mat] of saved) o.material = mat;
    backdrop.visible = true;
    scene.remove(models[k]);
  }

  // The mask grown by \`dilate\` pixels, for "outside".
  const grown = new Uint8Array(width * height);
  const d = ${dilate};
  for (let y = 0; y < height; y++) for (let x = 0; x < width; x++) {
    if (!mask[y * width + x]) continue;
    for (let yy = Math.max(0, y - d); yy <= Math.min(height - 1, y + d); yy++)
      for (let xx = Math.max(0, x - d); xx <= Math.min(width - 1, x + d); xx++) grown[yy * width + xx] = 1;
  }
  const a = frames.before.px, b = frames.after.px;
  const diffImg = ctx.createImageData(width, height), maskImg = ctx.createImageData(width, height);
  let maskPixels = 0, changed = 0, insideSum = 0, outPixels = 0, outSum = 0, outMax = 0, outChanged = 0;
  for (let i = 0; i < width * height; i++) {
    const dv = Math.max(Math.abs(a[4 * i] - b[4 * i]), Math.abs(a[4 * i + 1] - b[4 * i + 1]),
      Math.abs(a[4 * i + 2] - b[4 * i + 2]));
    const g = Math.min(255, dv * 4);
    diffImg.data.set([g, g, g, 255], 4 * i);
    const mv = mask[i] ? 255 : 0;
    maskImg.data.set([mv, mv, mv, 255], 4 * i);
    if (mask[i]) { maskPixels++; insideSum += dv; if (dv > ${threshold}) changed++; }
    if (!grown[i]) { outPixels++; outSum += dv; outMax = Math.max(outMax, dv); if (dv > ${threshold}) outChanged++; }
  }
  const png = (img) => { ctx.putImageData(img, 0, 0); return scratch.toDataURL('image/png'); };
  return {
    stats: {
      width, height, threshold: ${threshold}, dilate: d, webgl: glRenderer,
      transmissive_meshes: transmissiveMeshes, mask_pixels: maskPixels,
      changed_fraction: maskPixels ? changed / maskPixels : 0,
      inside_mean: maskPixels ? insideSum / maskPixels : 0,
      outside_pixels: outPixels, outside_max: outMax, outside_mean: outPixels ? outSum / outPixels : 0,
      outside_changed_fraction: outPixels ? outChanged / outPixels : 0,
      repeat_max: frames.repeatMax,
    },
    pngs: { before: frames.before.png, after: frames.after.png, mask: png(maskImg), diff: png(diffImg) },
  };
};
window.ready = true;
</script>`;

const beforeFile = path.resolve(args.before), afterFile = path.resolve(args.after);
const server = await serve({
  mounts: {
    '/three/': path.join(here, 'node_modules/three'),
    '/before/': path.dirname(beforeFile),
    '/after/': path.dirname(afterFile),
  },
  pages: { '/shot.html': ['text/html; charset=utf-8', PAGE] },
});
const browser = await launch({ width, height });
let result;
try {
  const page = await browser.context.newPage();
  const problems = [];
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  page.on('console', (m) => { if (m.type() === 'error') problems.push(`console error: ${m.text()}`); });
  // A missing file is a 404 (a console error) or a loader error; an aborted duplicate
  // fetch (net::ERR_ABORTED, as Chromium cancels one the loader no longer needs) is not.
  page.on('requestfailed', (r) => {
    const why = r.failure()?.errorText ?? '';
    if (!why.includes('ERR_ABORTED')) problems.push(`request failed: ${r.url()} (${why})`);
  });
  await page.goto(`${server.url}/shot.html`);
  await page.waitForFunction(() => window.ready === true, null, { timeout: 30_000 }).catch(() => {
    fail(`the three.js page did not start: ${problems.join('; ') || 'no error reported'}`);
  });
  result = await page.evaluate((o) => window.shoot(o), {
    before: `/before/${encodeURIComponent(path.basename(beforeFile))}`,
    after: `/after/${encodeURIComponent(path.basename(afterFile))}`,
    width, height,
  }).catch((e) => fail(`rendering failed: ${e.message}; ${problems.join('; ')}`));
  if (problems.length) fail(problems.join('; '));
} finally {
  await browser.close();
  await server.close();
}
await mkdir(args.out, { recursive: true });
for (const [name, url] of Object.entries(result.pngs)) {
  await writeFile(path.join(args.out, `${name}.png`), Buffer.from(url.split(',')[1], 'base64'));
}
if (result.stats.transmissive_meshes === 0) fail(`${args.after}: no mesh with a transmissive material`);
console.log(JSON.stringify({ before: args.before, after: args.after, ...result.stats }));
