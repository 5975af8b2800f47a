// imgpipe workbench page: plain ES modules, three.js vendored (no build step, no CDN).
// Mesh frame: mm, z up. Mask coordinates: calibration-image px (x right, y down).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { computeBoundsTree, acceleratedRaycast } from 'three-mesh-bvh';

THREE.BufferGeometry.prototype.computeBoundsTree = computeBoundsTree;
THREE.Mesh.prototype.raycast = acceleratedRaycast;

const $ = (s) => document.querySelector(s);
const token = new URLSearchParams(location.search).get('token') || '';
// This launch's page token (written into the page by the server): every change we send carries it,
// which a form or script on another site cannot do.
const pageToken = document.querySelector('meta[name="imgpipe-page"]')?.content || '';
const withToken = (url) => token ? url + (url.includes('?') ? '&' : '?') + 'token=' + encodeURIComponent(token) : url;

// Everything a test (or a curious user in the console) may want to inspect.
const wb = window.wb = { part: null, etag: '', faces: 0, sel: null, plan: null, job: null, ready: false, lastPickMs: NaN };

function say(text, error = false) {
  const m = $('#msg');
  m.textContent = text;
  m.className = error ? 'error' : '';
  if (error && text.includes('changed on disk') && wb.part) {
    const b = document.createElement('button');
    b.textContent = 'reload part';
    b.onclick = () => guarded(() => openPart(wb.part));
    m.append(' ', b);
  }
}

async function api(method, url, body, { etag = false, raw = false } = {}) {
  const headers = {};
  if (token) headers['Authorization'] = 'Bearer ' + token;
  if (method !== 'GET' && method !== 'HEAD') headers['X-Imgpipe-Page'] = pageToken;
  if (etag) headers['If-Match'] = wb.etag;
  let data = body;
  if (body !== undefined && !(body instanceof FormData)) {
    headers['Content-Type'] = 'application/json';
    data = JSON.stringify(body);
  }
  const r = await fetch(url, { method, headers, body: data });
  if (!r.ok) {
    let reason = r.status + ' ' + r.statusText;
    try { reason = (await r.json()).error || reason; } catch (e) { /* not JSON */ }
    throw new Error(reason);
  }
  if (raw) return r;
  const out = await r.json();
  if (out && out.etag) wb.etag = out.etag;
  return out;
}

async function guarded(fn) {
  try { return await fn(); } catch (e) { say(e.message, true); wb.lastError = e.message; return undefined; }
}

// ------------------------------------------------------------------ parts
async function loadParts() {
  const parts = await api('GET', '/api/parts');
  const ul = $('#parts');
  ul.innerHTML = '';
  for (const p of parts) {
    const li = document.createElement('li');
    li.textContent = `${p.id}: ${p.name || '(no name)'}`;
    li.dataset.id = p.id;
    li.onclick = () => guarded(() => openPart(p.id));
    ul.appendChild(li);
  }
  if (!parts.length) ul.innerHTML = '<li class="noimage">no parts yet: create one below</li>';
  return parts;
}

$('#new-part').addEventListener('submit', (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  guarded(async () => {
    const st = await api('POST', '/api/parts', {
      id: Number(f.get('id')), name: f.get('name'),
      camera: { aperture: f.get('aperture'), shutterspeed: f.get('shutterspeed'), iso: f.get('iso') },
    });
    await loadParts();
    await openPart(st.id);
    say(`created part ${st.id}`);
  });
});

async function refreshState() {
  const st = await api('GET', `/api/parts/${wb.part}`);
  wb.state = st;
  wb.etag = st.etag;
  $('#part-title').textContent = `Part ${st.id}: ${st.name}`;
  const err = $('#part-error');
  err.hidden = !st.error;
  err.textContent = st.error;
  $('#mesh-info').textContent = st.mesh ? `mesh: ${st.mesh}${st.has_mesh ? '' : ' (missing)'}${st.selection ? ', selection: ' + st.selection : ''}` : 'no mesh (a manual part, or upload one)';
  const ul = $('#regions');
  ul.innerHTML = '';
  const sel = $('#region-select');
  const keep = sel.value;
  sel.innerHTML = '';
  for (const r of st.regions) {
    const li = document.createElement('li');
    const mask = r.mask == null ? 'no mask yet' : (typeof r.mask === 'string' ? r.mask : Object.keys(r.mask)[0]);
    li.innerHTML = `region ${r.id}` + (r.setup != null ? ` (set-up ${r.setup})` : '') + ': ' + (r.has_image ? `${r.image}` : `<span class="noimage">no image yet</span>`) + `, ${mask}`;
    if (r.forecast) li.appendChild(forecastMark(r.forecast));
    li.onclick = () => { sel.value = String(r.id); showTab('mask'); guarded(openRegion); };
    ul.appendChild(li);
    const o = document.createElement('option');
    o.value = r.id;
    o.textContent = `region ${r.id}` + (r.has_image ? '' : ' (no image yet)');
    sel.appendChild(o);
  }
  if (!st.regions.length) ul.innerHTML = '<li class="noimage">no regions yet</li>';
  if (st.forecast_problem) {
    const li = document.createElement('li');
    li.className = 'forecast-problem';
    li.textContent = st.forecast_problem;
    ul.appendChild(li);
  }
  if (keep && [...sel.options].some((o) => o.value === keep)) sel.value = keep;
  return st;
}

// The last rehearsal's prediction for a region (rehearsal.json beside part.toml): its status, the reason,
// the true p95 per rehearsal run; marked when the part changed after that rehearsal.
function forecastMark(f) {
  const span = document.createElement('span');
  span.className = 'forecast ' + (f.status === 'ok' ? 'ok' : 'bad') + (f.stale ? ' stale' : '');
  const p95 = f.true_p95_px.filter((v) => v != null).map((v) => v.toFixed(2));
  span.textContent = ` — predicted ${f.status}` + (f.reason ? `: ${f.reason}` : '')
    + (p95.length ? ` (true p95 ${p95.join(', ')} px)` : '') + (f.stale ? ' (rehearsed before the part last changed)' : '');
  span.title = `imgpipe rehearse: ${f.statuses.join(', ')} over ${f.statuses.length} run(s)`;
  return span;
}

async function openPart(id) {
  if (wb.part !== id && source) { source.close(); source = null; wb.live = null; $('#live').innerHTML = ''; $('#live-title').textContent = ''; }
  wb.part = id;
  wb.ready = false;
  for (const li of document.querySelectorAll('#parts li')) li.classList.toggle('active', li.dataset.id === String(id));
  $('#part-box').hidden = false;
  const st = await refreshState();
  clearPlan();
  clearDefects();
  if (st.has_mesh) await guarded(loadMesh); else clearMesh();
  await guarded(loadSetups);
  await guarded(loadRuns);
  await guarded(refreshCapture);
  await guarded(openRegion);
  wb.ready = true;
  say(`part ${id} open`);
}

$('#mesh-file').addEventListener('change', (ev) => guarded(async () => {
  const f = ev.target.files[0];
  if (!f) return;
  const fd = new FormData();
  fd.append('file', f, f.name);
  await api('POST', `/api/parts/${wb.part}/mesh`, fd, { etag: true });
  ev.target.value = '';
  await openPart(wb.part);
  say(`mesh ${f.name} saved`);
}));

// ------------------------------------------------------------------ 3D view
const wrap = $('#canvas-wrap');
const renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
wrap.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xeef1f4);
const camera = new THREE.PerspectiveCamera(40, 1, 1, 1e5);
camera.up.set(0, 0, 1);
camera.position.set(400, -400, 300);
const controls = new OrbitControls(camera, renderer.domElement);
scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(1, -1, 2);
scene.add(sun);
wb.scene = scene;
wb.camera = camera;

let partMesh = null;       // THREE.Mesh, non-indexed: triangle i = mesh face i
let centroids = null;      // Float32Array (faces * 3), mm
const viewGroup = new THREE.Group();
viewGroup.name = 'views';
const planGroup = new THREE.Group();
planGroup.name = 'plan';
// The regions in part.toml, one group per fixture set-up (kept while plans are drawn and cleared).
const setupGroup = new THREE.Group();
setupGroup.name = 'setups';
scene.add(viewGroup, planGroup, setupGroup);
wb.setupGroup = setupGroup;
wb.viewGroup = viewGroup;

// Render on demand, not in a loop: software GL (no GPU) on a shared machine makes every frame count.
let frames = 0, pending = false;
function requestRender() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => { pending = false; renderer.render(scene, camera); wb.frames = ++frames; });
}
controls.addEventListener('change', requestRender);

function resize() {
  const w = wrap.clientWidth, h = Math.max(wrap.clientHeight, 300);
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  requestRender();
}
new ResizeObserver(resize).observe(wrap);
resize();

const COLORS = { 0: [0.72, 0.74, 0.76], 1: [0.2, 0.72, 0.35], 2: [0.42, 0.25, 0.55] };

function heat(c) {
  // cover count -> colour: uncovered red, 1 view yellow, more views towards green; -1 (not planned) grey.
  if (c < 0) return [0.55, 0.56, 0.58];
  if (c === 0) return [0.85, 0.12, 0.1];
  const t = Math.min((c - 1) / 3, 1);
  return [0.95 - 0.75 * t, 0.8, 0.15 + 0.2 * t];
}

function paintFaces() {
  if (!partMesh) return;
  const col = partMesh.geometry.getAttribute('color');
  const showHeat = wb.plan && $('#plan-info').dataset.heat !== 'off';
  for (let f = 0; f < wb.faces; f++) {
    const c = showHeat ? (wb.sel[f] === 2 ? COLORS[2] : heat(wb.plan.face_coverage[f])) : COLORS[wb.sel[f]];
    for (let k = 0; k < 3; k++) col.setXYZ(3 * f + k, c[0], c[1], c[2]);
  }
  col.needsUpdate = true;
  requestRender();
  const n1 = wb.sel.reduce((a, v) => a + (v === 1), 0), n2 = wb.sel.reduce((a, v) => a + (v === 2), 0);
  $('#sel-info').textContent = `${wb.faces} faces: ${n1} to inspect${n1 ? '' : ' (none chosen: all)'}, ${n2} excluded`;
}

function clearMesh() {
  if (partMesh) { scene.remove(partMesh); partMesh.geometry.dispose(); }
  partMesh = null;
  wb.faces = 0;
  $('#sel-info').textContent = 'no mesh';
}

async function loadMesh() {
  const t0 = performance.now();
  const T = wb.timings = {};
  const mark = (k) => { T[k] = Math.round(performance.now() - t0); };
  const r = await api('GET', `/api/parts/${wb.part}/mesh.glb`, undefined, { raw: true });
  const buf = await r.arrayBuffer();
  mark('fetch');
  const gltf = await new GLTFLoader().parseAsync(buf, '');
  mark('parse');
  let src = null;
  gltf.scene.traverse((o) => { if (o.isMesh && !src) src = o; });
  src.updateMatrixWorld(true);
  let geom = src.geometry.index ? src.geometry.toNonIndexed() : src.geometry.clone();
  geom.applyMatrix4(src.matrixWorld); // glTF is y-up: trimesh's exporter adds the z-up -> y-up node transform
  geom.deleteAttribute('normal');
  geom.computeVertexNormals();
  mark('nonindexed');
  const n = geom.getAttribute('position').count / 3;
  geom.setAttribute('color', new THREE.BufferAttribute(new Float32Array(n * 9), 3));
  clearMesh();
  // Pushed back in depth a little, so footprint rims drawn exactly on the surface stay in front of it.
  partMesh = new THREE.Mesh(geom, new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide, polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 }));
  scene.add(partMesh);
  wb.mesh = partMesh;
  wb.faces = n;
  const pos = geom.getAttribute('position').array;
  centroids = new Float32Array(n * 3);
  for (let f = 0; f < n; f++) for (let k = 0; k < 3; k++) centroids[3 * f + k] = (pos[9 * f + k] + pos[9 * f + 3 + k] + pos[9 * f + 6 + k]) / 3;
  mark('centroids');
  const saved = await api('GET', `/api/parts/${wb.part}/selection`);
  mark('selection');
  wb.sel = new Uint8Array(n);
  for (const f of saved.faces) wb.sel[f] = 1;
  for (const f of saved.exclude) wb.sel[f] = 2;
  paintFaces();
  mark('paint');
  geom.computeBoundingSphere();
  const s = geom.boundingSphere;
  controls.target.copy(s.center);
  camera.position.copy(s.center).add(new THREE.Vector3(1.6, -1.6, 1.2).multiplyScalar(s.radius * 1.4));
  camera.near = s.radius / 100; camera.far = s.radius * 100 + 2000;
  camera.updateProjectionMatrix();
  controls.update();
  requestRender();
  wb.meshLoadMs = performance.now() - t0;
  requestRender();
  // The BVH (fast picking) is built once the mesh is on screen: a click before that still picks, by brute force.
  requestAnimationFrame(() => requestAnimationFrame(() => {
    mark('frame');
    setTimeout(() => {
      if (partMesh && partMesh.geometry === geom) geom.computeBoundsTree({ indirect: true }); // indirect: triangle order = face order
      mark('bvh');
    }, 0);
  }));
}

const ray = new THREE.Raycaster();
ray.firstHitOnly = true;
function pick(ev) {
  const r = renderer.domElement.getBoundingClientRect();
  const p = new THREE.Vector2(((ev.clientX - r.left) / r.width) * 2 - 1, -((ev.clientY - r.top) / r.height) * 2 + 1);
  ray.setFromCamera(p, camera);
  const t0 = performance.now();
  const hit = partMesh ? ray.intersectObject(partMesh, false)[0] : undefined;
  wb.lastPickMs = performance.now() - t0;
  return hit;
}
wb.pickAt = (x, y) => { const r = renderer.domElement.getBoundingClientRect(); const h = pick({ clientX: r.left + x, clientY: r.top + y }); return h ? h.faceIndex : -1; };

const mark = () => Number(document.querySelector('input[name=mark]:checked').value);
const tool = () => document.querySelector('input[name=tool]:checked').value;
$('#tol').oninput = () => { $('#tol-out').textContent = $('#tol').value; };
$('#brush').oninput = () => { $('#brush-out').textContent = $('#brush').value; };

function brushAt(point) {
  const r2 = Number($('#brush').value) ** 2, m = mark();
  for (let f = 0; f < wb.faces; f++) {
    const dx = centroids[3 * f] - point.x, dy = centroids[3 * f + 1] - point.y, dz = centroids[3 * f + 2] - point.z;
    if (dx * dx + dy * dy + dz * dz <= r2) wb.sel[f] = m;
  }
  paintFaces();
}

let down = null, painting = false;
renderer.domElement.addEventListener('pointerdown', (ev) => {
  down = { x: ev.clientX, y: ev.clientY };
  if (tool() === 'brush' && partMesh) {
    const hit = pick(ev);
    if (hit) { painting = true; controls.enabled = false; brushAt(hit.point); }
  }
}, { capture: true }); // before OrbitControls' own listener: a brush stroke must not also rotate the view
renderer.domElement.addEventListener('pointermove', (ev) => {
  if (painting) { const hit = pick(ev); if (hit) brushAt(hit.point); return; }
  hover(ev);
});
renderer.domElement.addEventListener('pointerup', (ev) => {
  if (painting) { painting = false; controls.enabled = true; return; }
  if (!down || Math.hypot(ev.clientX - down.x, ev.clientY - down.y) > 4 || tool() !== 'grow' || !partMesh) return;
  const hit = pick(ev);
  if (!hit) return;
  const m = mark();
  guarded(async () => {
    const r = await api('POST', `/api/parts/${wb.part}/grow`, { face: hit.faceIndex, tolerance_deg: Number($('#tol').value) });
    for (const f of r.faces) wb.sel[f] = m;
    $('#plan-info').dataset.heat = 'off';
    paintFaces();
    say(`face ${hit.faceIndex}: ${r.faces.length} faces within ${$('#tol').value}° ${m === 1 ? 'to inspect' : m === 2 ? 'excluded' : 'cleared'}`);
  });
});

$('#save-sel').onclick = () => guarded(async () => {
  const faces = [], exclude = [];
  wb.sel.forEach((v, i) => { if (v === 1) faces.push(i); else if (v === 2) exclude.push(i); });
  await api('PUT', `/api/parts/${wb.part}/selection`, { faces, exclude }, { etag: true });
  say(`selection saved: ${faces.length} faces to inspect, ${exclude.length} excluded`);
  await refreshState();
});

// ------------------------------------------------------------------ set-ups
// One colour per set-up ([[part.setup]] 1..8, --setups allows 8); grey for regions shot at the part's one pose.
const SETUP_COLORS = ['#1565c0', '#e65100', '#2e7d32', '#6a1b9a', '#00838f', '#ad1457', '#9e9d24', '#4e342e'];
const setupColor = (s) => (s.setup == null ? '#757575' : SETUP_COLORS[(s.setup - 1) % SETUP_COLORS.length]);

// The written regions' views, coloured and named by set-up, with a legend under the 3D view.
async function loadSetups() {
  while (setupGroup.children.length) setupGroup.remove(setupGroup.children[0]);
  const info = $('#setup-info');
  info.innerHTML = '';
  const st = await api('GET', `/api/parts/${wb.part}/setups`);
  wb.setups = st;
  const several = st.setups.some((s) => s.setup != null);
  for (const s of st.setups) {
    const color = setupColor(s);
    const g = new THREE.Group();
    g.name = s.setup == null ? 'setup-none' : `setup-${s.setup}`;
    g.userData = { setup: s.setup, name: s.name, color, regions: s.regions.map((r) => r.id) };
    const pts = [];
    for (const r of s.regions) pts.push(new THREE.Vector3(...r.position), new THREE.Vector3(...r.aim));
    const axes = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color }));
    axes.name = 'setup-axes';
    g.add(axes);
    for (const r of s.regions) {
      // "set-up:region" just off the surface on the view's axis (the region alone where the part has one pose).
      const lab = label(several && s.setup != null ? `${s.setup}:${r.id}` : String(r.id), color);
      lab.name = 'setup-label';
      lab.position.set(...r.aim).addScaledVector(new THREE.Vector3(...r.direction), -0.1 * Math.hypot(...r.aim.map((a, k) => a - r.position[k])));
      const r0 = partMesh && partMesh.geometry.boundingSphere ? partMesh.geometry.boundingSphere.radius : 100;
      lab.scale.set(0.3 * r0, 0.15 * r0, 1);
      g.add(lab);
    }
    setupGroup.add(g);
    const row = document.createElement('div');
    row.className = 'setup';
    row.dataset.setup = s.setup == null ? '' : String(s.setup);
    row.style.color = color;
    row.textContent = `■ ${s.name}: ${s.regions.length} region(s) (${s.regions.map((r) => r.id).join(', ')})`;
    info.appendChild(row);
  }
  if (st.setups.length) info.title = 'each line: a written region\'s camera axis, from the camera to the point in focus, in the mesh frame of its set-up';
  if (st.note) { const d = document.createElement('div'); d.className = 'note'; d.textContent = st.note; info.append(d); }
  requestRender();
}

// ------------------------------------------------------------------ planning
function clearPlan() {
  for (const g of [viewGroup, planGroup]) {
    while (g.children.length) g.remove(g.children[0]);
  }
  wb.plan = null;
  $('#plan-info').textContent = '';
  $('#write-regions').disabled = true;
  paintFaces();
}

function label(text, color) {
  const c = document.createElement('canvas');
  c.width = 64; c.height = 32;
  const g = c.getContext('2d');
  g.fillStyle = color; g.font = 'bold 24px sans-serif'; g.textAlign = 'center'; g.textBaseline = 'middle';
  g.fillText(text, 32, 16);
  const s = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(c), depthTest: false }));
  s.userData.text = text;
  return s;
}

function drawPlan(plan) {
  clearPlan();
  wb.plan = plan;
  const order = new Map(plan.order.map((v, k) => [v, k + 1]));
  const [fx, fy] = plan.fov_deg.map((d) => Math.tan((d * Math.PI) / 360) * plan.standoff_mm);
  const scale = plan.footprint_radius_mm;
  for (const v of plan.views) {
    const g = new THREE.Group();
    g.userData = v;
    const color = v.reachable ? 0x1565c0 : 0xd50000;
    const P = new THREE.Vector3(...v.position), D = new THREE.Vector3(...v.direction).normalize();
    const q = new THREE.Quaternion().setFromUnitVectors(new THREE.Vector3(0, 0, 1), D);
    const corner = (sx, sy) => new THREE.Vector3(sx * fx, sy * fy, plan.standoff_mm).applyQuaternion(q).add(P);
    const c = [corner(-1, -1), corner(1, -1), corner(1, 1), corner(-1, 1)];
    const pts = [];
    for (let i = 0; i < 4; i++) pts.push(P, c[i], c[i], c[(i + 1) % 4]);
    const fr = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color, transparent: true, opacity: 0.4 }));
    fr.name = 'frustum';
    g.add(fr);
    // The footprint rim where it meets the surface (ray cast by the server), broken where it runs off
    // the part or jumps to another surface behind an edge.
    const rim = [], fp = v.footprint;
    for (let i = 0; i < fp.length; i++) {
      const a = fp[i], b = fp[(i + 1) % fp.length];
      if (a && b && Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]) < 0.5 * scale) rim.push(new THREE.Vector3(...a), new THREE.Vector3(...b));
    }
    const circle = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(rim), new THREE.LineBasicMaterial({ color: v.reachable ? 0x00897b : 0xd50000 }));
    circle.name = 'footprint';
    g.add(circle);
    const lab = label(order.has(v.index) ? String(order.get(v.index)) : '×' + v.index, v.reachable ? '#0d47a1' : '#d50000');
    // On the surface side of the footprint centre, where the user looks.
    lab.position.copy(P).addScaledVector(D, plan.standoff_mm - 0.15 * scale);
    lab.scale.set(scale * 0.5, scale * 0.25, 1);
    g.add(lab);
    viewGroup.add(g);
  }
  if (plan.order.length > 1) {
    const path = plan.order.map((i) => new THREE.Vector3(...plan.views[i].position));
    const line = new THREE.Line(new THREE.BufferGeometry().setFromPoints(path), new THREE.LineBasicMaterial({ color: 0xff6f00 }));
    line.name = 'order';
    planGroup.add(line);
  }
  const unc = [];
  plan.samples.cover.forEach((c, i) => { if (c === 0) unc.push(...plan.samples.points[i]); });
  const pg = new THREE.BufferGeometry();
  pg.setAttribute('position', new THREE.Float32BufferAttribute(unc, 3));
  const pts = new THREE.Points(pg, new THREE.PointsMaterial({ color: 0xd50000, size: 6, sizeAttenuation: false }));
  pts.name = 'uncovered';
  planGroup.add(pts);
  $('#plan-info').dataset.heat = 'on';
  paintFaces();
  const bad = plan.views.filter((v) => !v.reachable).length;
  // All of it, wrapped: the notes say what the plan leaves out.
  const info = $('#plan-info');
  info.textContent = `${plan.view_count} views (${bad} unreachable${plan.reach_checked ? '' : ': no part pose, reach not checked'}), coverage ${(100 * plan.coverage).toFixed(1)}% (reachable views: ${(100 * plan.coverage_reachable).toFixed(1)}%), ${unc.length / 3} uncovered samples; area bound ${plan.lower_bound} views`;
  info.title = 'area bound: the selected area over one view\'s usable footprint, the fewest views any plan could have';
  for (const n of plan.notes) { const d = document.createElement('div'); d.className = 'note'; d.textContent = n; info.append(d); }
  $('#write-regions').disabled = !plan.reach_checked;
  requestRender();
}

$('#plan').onclick = () => guarded(async () => {
  const opts = { sample_area_mm2: Number($('#sample-area').value) };
  if ($('#max-views').value) opts.max_views = Number($('#max-views').value);
  const job = await api('POST', `/api/parts/${wb.part}/plan`, opts);
  wb.job = job.job;
  wb.progressShown = [];
  const bar = $('#plan-progress');
  bar.hidden = false;
  bar.value = 0;
  for (;;) {
    const st = await api('GET', `/api/jobs/${job.job}`);
    showProgress(st);
    if (st.state === 'done') { drawPlan(st.plan); say(`planned in ${st.elapsed_s} s`); break; }
    if (st.state === 'failed' || st.state === 'cancelled') throw new Error(st.state === 'cancelled' ? 'plan cancelled' : st.error);
    await new Promise((r) => setTimeout(r, 200));
  }
});

// The planner's stages as they started (each with the time it began) and the bar at the current one.
function showProgress(st) {
  const bar = $('#plan-progress');
  bar.value = st.progress;
  bar.title = `${st.stage}: ${Math.round(100 * st.progress)}%`;
  wb.progressShown.push(st.progress);
  const ol = $('#plan-stages');
  ol.hidden = false;
  ol.innerHTML = '';
  st.history.forEach((h, i) => {
    const li = document.createElement('li');
    const next = st.history[i + 1];
    li.textContent = `${h.stage} ${Math.round(100 * h.progress)}%` + (next ? ` (${(next.t_s - h.t_s).toFixed(2)} s)` : '');
    li.dataset.stage = h.stage;
    li.dataset.progress = h.progress;
    li.className = next || st.state === 'done' ? 'done' : 'current';
    ol.appendChild(li);
  });
  say(st.state === 'done' ? `planned in ${st.elapsed_s} s` : `planning: ${st.stage}, ${Math.round(100 * st.progress)}% (${st.elapsed_s} s)`);
}

$('#write-regions').onclick = () => guarded(async () => {
  const force = wb.state.regions.length > 0;
  if (force && !confirm(`Replace the ${wb.state.regions.length} existing region(s) in part.toml?`)) return;
  const r = await api('POST', `/api/parts/${wb.part}/regions`, { job: wb.job, force }, { etag: true });
  say(`wrote ${r.regions} region(s) to part.toml (${r.skipped_unreachable} unreachable left out)`);
  await refreshState();
  await loadSetups();
});

const tip = $('#tooltip');
// Where a view's number is drawn: its footprint centre on the surface, mm.
const labelAt = (v) => new THREE.Vector3(...v.direction).multiplyScalar(wb.plan.standoff_mm).add(new THREE.Vector3(...v.position));
// Canvas px of view i's number (for tests: hover there to read its tooltip).
wb.screenOf = (i) => {
  const r = renderer.domElement.getBoundingClientRect();
  const p = labelAt(wb.plan.views[i]).project(camera);
  return [((p.x + 1) / 2) * r.width, ((1 - p.y) / 2) * r.height, p.z];
};
function hover(ev) {
  if (hoverDefect(ev)) return;
  if (!wb.plan || !viewGroup.children.length) { tip.hidden = true; return; }
  const r = renderer.domElement.getBoundingClientRect();
  let best = null, bestD = 14;
  for (const g of viewGroup.children) {
    const p = labelAt(g.userData).project(camera);
    const x = ((p.x + 1) / 2) * r.width, y = ((1 - p.y) / 2) * r.height;
    const d = Math.hypot(x - (ev.clientX - r.left), y - (ev.clientY - r.top));
    if (d < bestD && p.z < 1) { bestD = d; best = g.userData; }
  }
  if (!best) { tip.hidden = true; return; }
  tip.hidden = false;
  tip.style.left = ev.clientX - r.left + 12 + 'px';
  tip.style.top = ev.clientY - r.top + 12 + 'px';
  const k = wb.plan.order.indexOf(best.index);
  tip.textContent = `view ${best.index}` + (k >= 0 ? `, visited ${k + 1} of ${wb.plan.order.length}` : '') + (best.reachable ? '' : `: unreachable: ${best.reason}`);
}

// ------------------------------------------------------------------ defects
// A scored run's blobs (inspect.csv, through GET .../runs/{run}/defects) as marks on the part: each blob with a
// known centre_mm (part frame = the mesh's frame, mm) is a sphere there; hover one for its region, score and area.
const defectGroup = new THREE.Group();
defectGroup.name = 'defects';
defectGroup.renderOrder = 2;
scene.add(defectGroup);
wb.defectGroup = defectGroup;
const markGeom = new THREE.SphereGeometry(1, 16, 12);

function clearDefects() {
  while (defectGroup.children.length) { const m = defectGroup.children[0]; defectGroup.remove(m); m.material.dispose(); }
  wb.defects = null;
  $('#defect-info').textContent = '';
  requestRender();
}

async function showDefects(run) {
  const d = await api('GET', `/api/parts/${wb.part}/runs/${encodeURIComponent(run)}/defects`);
  clearDefects();
  wb.defects = d;
  // Big enough to see on the whole part, small enough not to hide a neighbour: a fiftieth of the part's size.
  const radius = partMesh ? partMesh.geometry.boundingSphere.radius / 50 : 2;
  const placed = d.defects.filter((b) => b.centre_mm);
  for (const b of placed) {
    const m = new THREE.Mesh(markGeom, new THREE.MeshBasicMaterial({ color: b.verdict === 'defect' ? 0xe53935 : 0xfb8c00 }));
    m.position.set(...b.centre_mm);
    m.scale.setScalar(radius);
    m.userData = b;
    m.name = 'defect';
    defectGroup.add(m);
  }
  const info = $('#defect-info');
  info.textContent = `run ${d.run}: ${placed.length} defect blob${placed.length === 1 ? '' : 's'} marked on the part`
    + (d.unplaced ? `, ${d.unplaced} not marked (no part pose known for their output)` : '')
    + `; ${d.scored} of ${d.outputs} outputs scored `;
  const hide = document.createElement('button');
  hide.textContent = 'hide';
  hide.onclick = clearDefects;
  info.append(hide);
  if (!partMesh && placed.length) say('no mesh to mark the defects on: upload the part\'s mesh', true);
  requestRender();
  return d;
}

// Canvas px (and depth) of defect mark i (for tests: its position on screen, and where to hover).
wb.defectScreen = (i) => {
  const r = renderer.domElement.getBoundingClientRect();
  const p = defectGroup.children[i].position.clone().project(camera);
  return [((p.x + 1) / 2) * r.width, ((1 - p.y) / 2) * r.height, p.z];
};

function defectText(b) {
  return `defect: region ${b.region}, score ${b.score.toFixed(2)}, area ${Math.round(b.area_px)} px`
    + ` at (${b.centre_mm.map((v) => v.toFixed(1)).join(', ')}) mm; ${b.file}`;
}

function hoverDefect(ev) {
  if (!defectGroup.children.length) return false;
  const r = renderer.domElement.getBoundingClientRect();
  let best = null, bestD = 10;
  for (const m of defectGroup.children) {
    const p = m.position.clone().project(camera);
    const d = Math.hypot(((p.x + 1) / 2) * r.width - (ev.clientX - r.left), ((1 - p.y) / 2) * r.height - (ev.clientY - r.top));
    if (d < bestD && p.z < 1) { bestD = d; best = m.userData; }
  }
  if (!best) return false;
  tip.hidden = false;
  tip.style.left = ev.clientX - r.left + 12 + 'px';
  tip.style.top = ev.clientY - r.top + 12 + 'px';
  tip.textContent = defectText(best);
  return true;
}

// ------------------------------------------------------------------ masks
const cv = $('#mask-canvas'), ctx = cv.getContext('2d');
const mk = { img: null, size: null, scale: 1, mask: null, drag: null, poly: [], maskImg: null };
wb.mk = mk;

function currentRegion() {
  const id = Number($('#region-select').value);
  return wb.state && wb.state.regions.find((r) => r.id === id);
}
$('#region-select').onchange = () => guarded(openRegion);

async function openRegion() {
  const r = currentRegion();
  if (!r) {
    mk.img = null; mk.mask = null; mk.poly = [];
    ctx.clearRect(0, 0, cv.width, cv.height);
    $('#mask-info').textContent = 'no regions yet';
    return;
  }
  mk.mask = r.mask && typeof r.mask === 'object' ? r.mask : null;
  mk.poly = [];
  mk.img = null;
  mk.maskImg = null;
  mk.size = r.size || [6240, 4160];
  $('#mask-info').textContent = r.has_image ? `${r.image}, ${mk.size[0]}x${mk.size[1]} px` : 'no image yet: draw on the sensor frame (6240x4160 px)';
  mk.scale = Math.min(960 / mk.size[0], 640 / mk.size[1]);
  cv.width = Math.round(mk.size[0] * mk.scale);
  cv.height = Math.round(mk.size[1] * mk.scale);
  if (r.has_image) {
    const resp = await api('GET', `/api/parts/${wb.part}/regions/${r.id}/image`, undefined, { raw: true });
    mk.img = await createImageBitmap(await resp.blob());
  }
  if (typeof r.mask === 'string') {
    // An image mask (e.g. written by imgpipe plan: the part in focus, clear of glare): shown as it is.
    const resp = await api('GET', `/api/parts/${wb.part}/regions/${r.id}/mask-image`, undefined, { raw: true });
    mk.maskImg = await maskOverlay(await createImageBitmap(await resp.blob()));
  }
  drawMask();
}

// The image mask as an overlay at the canvas size: transparent where it keeps, dimmed where it drops.
async function maskOverlay(bitmap) {
  const c = document.createElement('canvas');
  c.width = cv.width; c.height = cv.height;
  const x = c.getContext('2d');
  x.drawImage(bitmap, 0, 0, c.width, c.height);
  const d = x.getImageData(0, 0, c.width, c.height);
  for (let i = 0; i < d.data.length; i += 4) {
    const keep = d.data[i] > 127;
    d.data[i] = d.data[i + 1] = d.data[i + 2] = 0;
    d.data[i + 3] = keep ? 0 : 153;
  }
  x.putImageData(d, 0, 0);
  return c;
}

function shapePath(m, begin = true) {
  const s = mk.scale;
  if (begin) ctx.beginPath();
  if (m.rect) { const [x, y, w, h] = m.rect; ctx.rect(x * s, y * s, w * s, h * s); }
  else if (m.circle) { const [x, y, r] = m.circle; ctx.moveTo((x + r) * s, y * s); ctx.arc(x * s, y * s, r * s, 0, 2 * Math.PI); ctx.closePath(); }
  else if (m.polygon) { m.polygon.forEach(([x, y], i) => (i ? ctx.lineTo(x * s, y * s) : ctx.moveTo(x * s, y * s))); ctx.closePath(); }
}

function drawMask() {
  ctx.clearRect(0, 0, cv.width, cv.height);
  if (mk.img) ctx.drawImage(mk.img, 0, 0, cv.width, cv.height);
  const m = mk.drag ? mk.drag.mask : mk.poly.length ? null : mk.mask;
  if (!m && !mk.poly.length && mk.maskImg) ctx.drawImage(mk.maskImg, 0, 0);
  if (m) {
    // Preview: what the mask drops is dimmed, what it keeps stays bright.
    ctx.save();
    ctx.fillStyle = 'rgba(0, 0, 0, 0.6)';
    ctx.beginPath();
    ctx.rect(0, 0, cv.width, cv.height);
    shapePath(m, false);
    ctx.fill('evenodd');
    ctx.restore();
    shapePath(m);
    ctx.strokeStyle = '#00e676'; ctx.lineWidth = 2; ctx.stroke();
    ctx.fillStyle = '#00e676';
    for (const [x, y] of handles(m)) ctx.fillRect(x * mk.scale - 4, y * mk.scale - 4, 8, 8);
  }
  if (mk.poly.length) {
    const s = mk.scale;
    ctx.beginPath();
    mk.poly.forEach(([x, y], i) => (i ? ctx.lineTo(x * s, y * s) : ctx.moveTo(x * s, y * s)));
    if (mk.hover) ctx.lineTo(mk.hover[0] * s, mk.hover[1] * s);
    ctx.strokeStyle = '#ffea00'; ctx.lineWidth = 2; ctx.stroke();
    for (const [x, y] of mk.poly) { ctx.fillStyle = '#ffea00'; ctx.fillRect(x * s - 3, y * s - 3, 6, 6); }
  }
}

const shape = () => document.querySelector('input[name=shape]:checked').value;
const toPx = (ev) => { const r = cv.getBoundingClientRect(); return [((ev.clientX - r.left) / r.width) * mk.size[0], ((ev.clientY - r.top) / r.height) * mk.size[1]]; };
const r1 = (v) => Math.round(v * 10) / 10;

// Edit handles of the current mask (calibration px): polygon corners, rect corners, circle centre and rim.
function handles(m) {
  if (!m) return [];
  if (m.polygon) return m.polygon.map((q) => [q[0], q[1]]);
  if (m.rect) { const [x, y, w, h] = m.rect; return [[x, y], [x + w, y], [x + w, y + h], [x, y + h]]; }
  if (m.circle) { const [x, y, r] = m.circle; return [[x, y], [x + r, y]]; }
  return [];
}
function moveHandle(m, i, p) {
  const q = [r1(p[0]), r1(p[1])];
  if (m.polygon) { const poly = m.polygon.map((v) => v.slice()); poly[i] = q; return { polygon: poly }; }
  if (m.rect) {
    const c = handles(m), o = c[(i + 2) % 4];
    return { rect: [r1(Math.min(o[0], q[0])), r1(Math.min(o[1], q[1])), r1(Math.abs(q[0] - o[0])), r1(Math.abs(q[1] - o[1]))] };
  }
  const [x, y, r] = m.circle;
  return i === 0 ? { circle: [q[0], q[1], r] } : { circle: [x, y, r1(Math.hypot(q[0] - x, q[1] - y))] };
}
function handleAt(p) {
  const tol = 8 / mk.scale; // 8 screen px
  const hs = handles(mk.mask);
  for (let i = 0; i < hs.length; i++) if (Math.hypot(hs[i][0] - p[0], hs[i][1] - p[1]) <= tol) return i;
  return -1;
}

cv.addEventListener('pointerdown', (ev) => {
  const p = toPx(ev);
  const h = mk.poly.length ? -1 : handleAt(p);
  if (h >= 0) { mk.drag = { handle: h, mask: mk.mask }; cv.setPointerCapture(ev.pointerId); return; }
  if (shape() === 'polygon') { mk.poly.push([r1(p[0]), r1(p[1])]); drawMask(); return; }
  mk.drag = { start: p, mask: null };
  cv.setPointerCapture(ev.pointerId);
});
cv.addEventListener('pointermove', (ev) => {
  const p = toPx(ev);
  if (mk.poly.length) { mk.hover = p; drawMask(); return; }
  if (!mk.drag) return;
  if (mk.drag.handle !== undefined) { mk.drag.mask = moveHandle(mk.mask, mk.drag.handle, p); drawMask(); return; }
  const [x0, y0] = mk.drag.start;
  mk.drag.mask = shape() === 'rect'
    ? { rect: [r1(Math.min(x0, p[0])), r1(Math.min(y0, p[1])), r1(Math.abs(p[0] - x0)), r1(Math.abs(p[1] - y0))] }
    : { circle: [r1(x0), r1(y0), r1(Math.hypot(p[0] - x0, p[1] - y0))] };
  drawMask();
});
cv.addEventListener('pointerup', () => {
  if (!mk.drag) return;
  if (mk.drag.mask) mk.mask = mk.drag.mask;
  mk.drag = null;
  drawMask();
});
function closePolygon() {
  if (mk.poly.length) { mk.mask = { polygon: mk.poly }; mk.poly = []; mk.hover = null; drawMask(); }
}
cv.addEventListener('dblclick', closePolygon);
$('#poly-close').onclick = closePolygon;
window.addEventListener('keydown', (ev) => {
  if (ev.key === 'Enter' && mk.poly.length) closePolygon();
  if (ev.key === 'Escape') { mk.poly = []; mk.drag = null; drawMask(); }
});

$('#save-mask').onclick = () => guarded(async () => {
  const r = currentRegion();
  if (!r) throw new Error('no region to save a mask for');
  if (mk.poly.length) closePolygon();
  if (!mk.mask) throw new Error('draw a mask first (rectangle, circle or polygon)');
  await api('PUT', `/api/parts/${wb.part}/regions/${r.id}/mask`, { mask: mk.mask }, { etag: true });
  say(`region ${r.id}: mask saved (${Object.keys(mk.mask)[0]})`);
  await refreshState();
});

$('#mask-file').addEventListener('change', (ev) => guarded(async () => {
  const f = ev.target.files[0], r = currentRegion();
  if (!f || !r) return;
  const fd = new FormData();
  fd.append('file', f, f.name);
  await api('POST', `/api/parts/${wb.part}/regions/${r.id}/mask-image`, fd, { etag: true });
  ev.target.value = '';
  say(`region ${r.id}: mask image saved`);
  await refreshState();
  await openRegion();
}));

// ------------------------------------------------------------------ runs
async function loadRuns() {
  const runs = await api('GET', `/api/parts/${wb.part}/runs`);
  const ul = $('#runs');
  ul.innerHTML = runs.length ? '' : '<li class="noimage">no runs yet</li>';
  for (const r of runs) {
    const li = document.createElement('li');
    li.dataset.run = r.run;
    li.innerHTML = '<b></b> <span class="counts"></span> <span class="error" hidden></span> ';
    li.querySelector('b').textContent = r.run;
    const live = wb.live && wb.live.run === r.run && !wb.live.done;
    runCounts(li, live ? liveCounts() : r, live);
    if (r.manifest_error) { const e = li.querySelector('.error'); e.hidden = false; e.textContent = r.manifest_error; }
    if (r.report) {
      const a = document.createElement('a');
      a.href = withToken(`/api/parts/${wb.part}/runs/${encodeURIComponent(r.run)}/report`);
      a.target = '_blank';
      a.textContent = 'report';
      li.append(a, ' ');
    }
    const b = document.createElement('button');
    b.textContent = 'follow';
    b.onclick = () => follow(r.run);
    li.appendChild(b);
    if (r.inspected) {
      const d = document.createElement('button');
      d.textContent = 'defects';
      d.className = 'defects';
      d.title = "mark this run's defect blobs (imgpipe inspect) on the part";
      d.onclick = () => guarded(() => showDefects(r.run));
      li.append(' ', d);
    }
    ul.appendChild(li);
  }
}

// A run's entry: its shots (from the journal) and, once processed, manifest.csv's counts; live while followed.
function runCounts(li, r, live = false) {
  const c = r.captured;
  const status = Object.entries(r.status).map(([k, v]) => `${v} ${k}`).join(', ');
  const taken = `${c.shots} shot${c.shots === 1 ? '' : 's'}` + (c.rejects ? `, ${c.rejects} rejected` : '') + (c.faults ? `, ${c.faults} fault${c.faults === 1 ? '' : 's'}` : '');
  const state = r.ended ? '' : live ? ' (capturing)' : ' (no end recorded: still running elsewhere, or stopped without one)';
  const el = li.querySelector('.counts');
  el.textContent = taken + (status ? ': ' + status : '') + state;
  el.classList.toggle('live', live);
}
// The followed run's counts as the page has seen them land (the journal's shots, rejects and faults; the results).
function liveCounts() {
  const status = {};
  for (const s of Object.values(wb.live.shots)) if (!['captured', 'rejected'].includes(s.status)) status[s.status] = (status[s.status] || 0) + 1;
  return { captured: wb.live.counts, status: Object.fromEntries(Object.entries(status).sort()), ended: wb.live.ended };
}
function showLiveCounts() {
  const li = [...document.querySelectorAll('#runs li')].find((x) => x.dataset.run === wb.live.run);
  if (li) runCounts(li, liveCounts(), !wb.live.done);
}

// Following a run: each shot appears as the journal records it ("captured"), then takes its
// processing status (ok, flagged, quarantined, failed, skipped, with the reason) as the result
// lands in the dataset's manifest.csv. wb.live: file -> {region, status, reason, seen: [statuses]}.
let source = null;
const STATUS_TEXT = { captured: 'captured', ok: 'ok', flagged: 'flagged', quarantined: 'quarantined', failed: 'failed', skipped: 'skipped', rejected: 'rejected' };
function shotRow(file, region) {
  let s = wb.live.shots[file];
  if (!s) {
    const li = document.createElement('li');
    li.dataset.file = file;
    li.innerHTML = '<span class="where"></span> <b class="status"></b> <span class="reason"></span>';
    $('#live').appendChild(li);
    s = wb.live.shots[file] = { file, region, status: '', reason: '', seen: [], li };
  }
  if (region != null) s.region = region;
  return s;
}
function setStatus(s, status, reason) {
  s.status = status;
  s.reason = reason || '';
  s.seen.push(status);
  s.li.className = 'shot ' + status;
  s.li.dataset.status = status;
  s.li.querySelector('.where').textContent = (s.region != null ? `region ${s.region}: ` : '') + s.file;
  s.li.querySelector('.status').textContent = STATUS_TEXT[status] || status;
  // Reasons start with the shot's path ("/.../region_02.jpg: registration rejected: ..."): the list shows what
  // follows it, the tooltip all of it.
  const cut = s.reason.indexOf(s.file + ': ');
  s.li.querySelector('.reason').textContent = cut >= 0 ? s.reason.slice(cut + s.file.length + 2) : s.reason;
  s.li.title = s.reason;
}
function note(text, cls) {
  const li = document.createElement('li');
  li.textContent = text;
  li.className = cls;
  $('#live').appendChild(li);
}
function follow(run) {
  if (source) source.close();
  const zero = () => ({ shots: 0, rejects: 0, faults: 0 });
  wb.live = { run, shots: {}, ended: false, done: false, events: [], counts: zero() };
  source = new EventSource(withToken(`/api/parts/${wb.part}/runs/${encodeURIComponent(run)}/events`));
  // Every (re)connect replays the run from its start: begin again with an empty list.
  source.addEventListener('open', () => { $('#live').innerHTML = ''; wb.live.shots = {}; wb.live.events = []; wb.live.counts = zero(); });
  source.addEventListener('record', (ev) => {
    const rec = JSON.parse(ev.data);
    wb.live.events.push(rec.event);
    wb.live.ended = rec.event === 'run_end';
    if (['shot', 'reject', 'fault'].includes(rec.event)) wb.live.counts[rec.event + 's']++;
    if (rec.event === 'shot') setStatus(shotRow(rec.file, rec.region), 'captured');
    else if (rec.event === 'reject') {
      // The shot service (a bad file, a wrong exposure) or processing (quarantined) rejected it.
      const s = wb.live.shots[rec.file];
      if (s) setStatus(s, s.status === 'captured' ? 'rejected' : s.status, s.status === 'captured' ? rec.reason : s.reason);
      else note(`rejected ${rec.file || ''}: ${rec.reason || ''}`, 'reject');
    } else if (rec.event === 'fault') note(`fault: ${rec.message || rec.kind || ''}`, 'fault');
    else if (rec.event === 'run_start') note(`run ${rec.resume ? 'resumed' : 'started'}`, 'run_start');
    else if (rec.event === 'run_end') note('capture ended' + (Object.keys(wb.live.shots).length ? '; finishing processing…' : ''), 'run_end');
    showLiveCounts();
    scrollLive();
  });
  source.addEventListener('result', (ev) => {
    const row = JSON.parse(ev.data);
    wb.live.events.push('result');
    setStatus(shotRow(row.file, row.region), row.status, row.reason);
    showLiveCounts();
  });
  source.addEventListener('end', (ev) => {
    source.close();
    const end = wb.live.end = JSON.parse(ev.data);
    wb.live.done = true;
    showLiveCounts();
    if (end.files.length) {
      // A shot the dataset does not list (re-shot since) stays as it was processed, marked so.
      const kept = new Set(end.files);
      for (const s of Object.values(wb.live.shots)) {
        if (!kept.has(s.file) && s.status !== 'captured') { s.li.classList.add('superseded'); s.li.querySelector('.status').textContent += ' (re-shot)'; }
      }
    }
    const counts = Object.entries(end.counts).map(([k, v]) => `${v} ${k}`).join(', ');
    note(`done (${end.why})` + (counts ? `: manifest.csv ${counts}` : '') + (end.manifest_error ? `; ${end.manifest_error}` : ''), 'end');
    $('#live-title').textContent = `run ${run}:`;
    guarded(loadRuns);
  });
  say(`following run ${run}`);
  $('#live-title').textContent = `run ${run}, as it lands:`;
  const box = $('#capture-box');
  if (box.getBoundingClientRect().top < $('aside').getBoundingClientRect().top) box.scrollIntoView({ block: 'start' });
}
// The newest row in view, unless the user scrolled up to read an older one.
function scrollLive() {
  const ol = $('#live');
  if (ol.scrollHeight - ol.scrollTop - ol.clientHeight < 60) ol.scrollTop = ol.scrollHeight;
}
$('#runs-refresh').onclick = () => guarded(loadRuns);

// ------------------------------------------------------------------ capture
// Start, pause and stop a capture of the open part with the devices cell.toml selects (announced as the
// CLI announces them); a real robot moves only after the person confirms the plan, as at the CLI's prompt.
const ENDED_TEXT = { done: 'done', problem: 'ended with regions to redo', paused: 'paused', stopped: 'stopped', fault: 'stopped on a fault', refused: 'not started', failed: 'could not start' };
function deviceLine(kind, backend, simulated, detail) {
  const d = document.createElement('div');
  const tag = document.createElement('span');
  tag.className = 'dev ' + (simulated ? 'sim' : 'real');
  tag.textContent = `${simulated ? 'SIMULATED' : 'REAL'} ${kind.toUpperCase()}`;
  d.append(tag, `backend=${backend}` + (detail ? `  ${detail}` : ''));
  d.dataset.kind = kind;
  d.dataset.simulated = simulated;
  return d;
}
function showDevices(cellDevices, job) {
  const box = $('#devices');
  box.innerHTML = '';
  if (job && job.devices.length) {
    for (const d of job.devices) box.append(deviceLine(d.kind, d.backend, d.simulated, d.detail));
  } else if (cellDevices.error) {
    const e = document.createElement('div');
    e.className = 'error';
    e.textContent = cellDevices.error;
    box.append(e);
  } else {
    for (const kind of ['robot', 'camera']) box.append(deviceLine(kind, cellDevices[kind].backend, cellDevices[kind].simulated, '(cell.toml)'));
  }
}
function showCapture(job) {
  wb.capture = job;
  const mine = job && job.part === wb.part;
  const active = !!(job && job.active);
  $('#cap-start').disabled = active;
  // Whichever part is open: the robot is the cell's.
  $('#cap-pause').disabled = !active || job.state === 'stopping';
  $('#cap-stop').disabled = !active;
  const resumable = mine && !active && ['paused', 'stopped', 'fault', 'problem'].includes(job.state) && job.result && job.result.missing.length > 0;
  const rb = $('#cap-resume');
  rb.hidden = !resumable;
  if (resumable) rb.title = `resume run ${job.run}: shoot the ${job.result.missing.length} region(s) still missing`;
  const st = $('#cap-status');
  st.className = job && ['fault', 'failed', 'refused'].includes(job.state) ? 'error' : '';
  if (!job) { st.textContent = ''; return; }
  const where = mine ? '' : ` (part ${job.part})`;
  const n = job.planned + (job.done_before.length ? ` (${job.done_before.length} already shot)` : '');
  st.textContent = active
    ? `run ${job.run}${where}: ${job.state === 'confirm' ? 'waiting for your confirmation' : job.state}, ${job.shots} of ${n} shots` + (job.region != null && job.state === 'running' ? `, region ${job.region}` : '')
    : `run ${job.run}${where}: ${ENDED_TEXT[job.state] || job.state}` + (job.message ? `; ${job.message}` : '');
}
async function refreshCapture() {
  const st = await api('GET', '/api/capture');
  wb.cellDevices = st.devices;
  showDevices(st.devices, st.capture);
  showCapture(st.capture);
  if (st.capture && st.capture.active) watchCapture(st.capture.job);
}

// The CLI's confirmation before a real robot moves: the plan's table, "N moves of a REAL robot", "Move the robot?" (default no).
function askToMove(c) {
  const dlg = $('#confirm-move');
  $('#confirm-robot').textContent = `REAL ROBOT backend=${c.robot}`;
  const t = document.createElement('table');
  t.innerHTML = '<tr><th>region</th><th>file</th><th>q1..q6 (deg)</th><th>TCP x, y, z (mm)</th></tr>';
  for (const r of c.rows) {
    const tr = t.insertRow();
    for (const v of [r.region, r.file, r.joints_deg.map((q) => q.toFixed(2)).join(' '), r.tcp_mm ? r.tcp_mm.map((x) => x.toFixed(1)).join(' ') : '-']) tr.insertCell().textContent = v;
  }
  $('#confirm-table').replaceChildren(t);
  $('#confirm-text').textContent = c.text;
  $('#confirm-question').textContent = c.question;
  dlg.returnValue = '';
  dlg.showModal();
  return new Promise((resolve) => dlg.addEventListener('close', () => resolve(dlg.returnValue === 'yes'), { once: true }));
}

let watching = null;
async function watchCapture(jobId) {
  if (watching === jobId) return;
  watching = jobId;
  let asked = false;
  try {
    for (;;) {
      const job = await api('GET', `/api/captures/${jobId}`);
      showDevices(wb.cellDevices || {}, job);
      showCapture(job);
      if (job.state === 'confirm' && !asked) {
        asked = true;
        const move = await askToMove(job.confirm);
        await guarded(() => api('POST', `/api/captures/${jobId}/confirm`, { move }));
        continue;
      }
      if (job.state !== 'confirm' && $('#confirm-move').open) $('#confirm-move').close();
      // Follow the run once it exists (after the confirmation: nothing is written before).
      // (once per capture: a resume is a new one, and follows the run again from its start)
      if (job.part === wb.part && (job.state === 'running' || !job.active) && job.state !== 'refused' && job.state !== 'failed'
          && wb.followed !== job.job) {
        wb.followed = job.job;
        await loadRuns();
        follow(job.run);
      }
      if (!job.active) {
        say(`capture ${job.run}: ${ENDED_TEXT[job.state] || job.state}` + (job.message ? `; ${job.message}` : ''), ['fault', 'failed', 'refused'].includes(job.state));
        await loadRuns();
        break;
      }
      await new Promise((r) => setTimeout(r, 300));
    }
  } finally {
    watching = null;
  }
}
async function startCapture(resume) {
  const body = { process: $('#cap-process').checked };
  if (resume) body.resume = resume;
  const job = await api('POST', `/api/parts/${wb.part}/capture`, body);
  showDevices(wb.cellDevices || {}, job);
  showCapture(job);
  say(`capture ${job.run} ${resume ? 'resumed' : 'started'}`);
  watchCapture(job.job);
}
$('#cap-start').onclick = () => guarded(() => startCapture(null));
$('#cap-resume').onclick = () => guarded(() => startCapture(wb.capture.run));
$('#cap-pause').onclick = () => guarded(async () => { showCapture(await api('POST', `/api/captures/${wb.capture.job}/pause`)); });
$('#cap-stop').onclick = () => guarded(async () => { showCapture(await api('POST', `/api/captures/${wb.capture.job}/stop`)); });

// ------------------------------------------------------------------ tabs and start
function showTab(name) {
  for (const b of document.querySelectorAll('#tabs button')) b.classList.toggle('active', b.dataset.tab === name);
  for (const t of document.querySelectorAll('.tab')) t.hidden = t.id !== name;
  if (name === 'view3d') resize();
}
for (const b of document.querySelectorAll('#tabs button')) b.onclick = () => showTab(b.dataset.tab);

guarded(async () => {
  const parts = await loadParts();
  const want = Number(new URLSearchParams(location.search).get('part')) || (parts[0] && parts[0].id);
  if (want) await openPart(want);
  wb.ready = true;
});
