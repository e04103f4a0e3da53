// The exo GUI page: a websocket client of `exo gui` (host/exo/gui/server.py).
// World frame: the arm's base frame, z up, metres. Angles on the page are degrees.
import * as THREE from './vendor/three.min.js';

const $ = (id) => document.getElementById(id);
const PLOT_WINDOW = 10;        // s of board time in the live plots
const TRAIL_POINTS = 2000;     // hand positions kept in the trail
const DEFAULT_VIEW = { position: [0.75, -0.85, 0.75], target: [0.15, 0.0, 0.2], fov: 45 };

// everything a test or benchmark reads from the page
const exo = window.exo = {
  ws: null, client: null, config: null, tel: null, you: false, plan: null, lastPick: null,
  drawnT: null, drawnSeq: null, framesDrawn: 0, messages: 0, replies: {}, shownFault: false,
};

// ------------------------------------------------------------------ websocket
let reqId = 0;
const pending = new Map();
function request(cmd, args = {}) {
  return new Promise((resolve) => {
    if (!exo.ws || exo.ws.readyState !== 1) { resolve({ ok: false, error: 'not connected to exo gui' }); return; }
    const id = ++reqId;
    pending.set(id, resolve);
    exo.ws.send(JSON.stringify({ id, cmd, ...args }));
  });
}
exo.request = request;

function connect() {
  const params = new URLSearchParams(location.search);
  const q = new URLSearchParams();
  if (params.get('token')) q.set('token', params.get('token'));
  if (params.get('name')) q.set('name', params.get('name'));
  const ws = new WebSocket(`ws://${location.host}/ws?${q}`);
  exo.ws = ws;
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    exo.messages++;
    if (m.type === 'tel') { onTelemetry(m); ws.send('{"cmd":"ack"}'); }
    else if (m.type === 'reply') { const r = pending.get(m.id); pending.delete(m.id); exo.replies[m.cmd] = m; if (r) r(m); }
    else if (m.type === 'hello') onHello(m);
    else if (m.type === 'control') onControl(m);
    else if (m.type === 'event') addEvent(m.text, m.kind);
    else if (m.type === 'motion') onMotionEnd(m);
    else if (m.type === 'motion_plot') onMotionPlot(m);
    else if (m.type === 'motion_compare') onMotionCompare(m);
  };
  ws.onclose = () => {
    $('state').textContent = 'DISCONNECTED'; $('state').className = 'state';
    $('control').textContent = 'no connection to exo gui: retrying';
    setTimeout(connect, 2000);
  };
}

// ----------------------------------------------------------------- 3D scene
const view = $('view3d');
// Without WebGL (an old browser, a locked-down lab PC) the page still works: no 3D view,
// everything else as usual.
const renderer = (() => {
  try { return new THREE.WebGLRenderer({ antialias: false }); } catch (e) {
    exo.noWebGL = String(e.message || e);
    return { domElement: document.createElement('canvas'), setPixelRatio() {}, setSize() {}, render() {} };
  }
})();
renderer.setPixelRatio(1);
view.appendChild(renderer.domElement);
if (exo.noWebGL) {
  const note = document.createElement('div'); note.className = 'no-webgl';
  note.textContent = `No 3D view: this browser has no WebGL (${exo.noWebGL}). Everything else works.`;
  view.appendChild(note);
}
const scene = new THREE.Scene();
exo.threeScene = scene;
scene.background = new THREE.Color(0xf7f9fb);
const camera = new THREE.PerspectiveCamera(DEFAULT_VIEW.fov, 1, 0.01, 20);
camera.up.set(0, 0, 1);
const controls = new THREE.OrbitControls(camera, renderer.domElement);
controls.addEventListener('change', () => { dirty = true; });
scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.5); sun.position.set(1, -1, 2); scene.add(sun);
const grid = new THREE.GridHelper(1.2, 12, 0x99aabb, 0xdde3ea); grid.rotation.x = Math.PI / 2; scene.add(grid);
scene.add(new THREE.AxesHelper(0.15));
let dirty = true;

function setView(v) {
  const p = v.position || DEFAULT_VIEW.position, t = v.target || DEFAULT_VIEW.target;
  camera.position.set(...p); controls.target.set(...t);
  camera.fov = v.fov || DEFAULT_VIEW.fov; camera.updateProjectionMatrix();
  controls.update(); dirty = true;
}
exo.setView = setView;
exo.camera = () => ({ position: camera.position.toArray(), target: controls.target.toArray(), fov: camera.fov,
  up: camera.up.toArray(), width: view.clientWidth, height: view.clientHeight });

function resize() {
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h); camera.aspect = w / h; camera.updateProjectionMatrix(); dirty = true;
}
window.addEventListener('resize', resize);

// a chain of links (cylinders) and joints (spheres) through given points
function makeChain(color, opacity, radius) {
  const group = new THREE.Group();
  const mat = new THREE.MeshStandardMaterial({ color, transparent: opacity < 1, opacity, depthWrite: opacity >= 1 });
  const cyl = new THREE.CylinderGeometry(radius, radius, 1, 12);
  const sph = new THREE.SphereGeometry(radius * 1.6, 12, 8);
  const links = [], joints = [];
  scene.add(group);
  return {
    group,
    // the joint positions as drawn in the scene (read by the tests)
    drawn: () => (group.visible ? joints.map((m) => m.position.toArray()) : null),
    update(points) {
      group.visible = !!points;
      if (!points) return;
      while (links.length < points.length - 1) { const m = new THREE.Mesh(cyl, mat); links.push(m); group.add(m); }
      while (joints.length < points.length) { const m = new THREE.Mesh(sph, mat); joints.push(m); group.add(m); }
      const up = new THREE.Vector3(0, 1, 0);
      for (let i = 0; i < points.length; i++) joints[i].position.set(...points[i]);
      for (let i = 0; i < points.length - 1; i++) {
        const a = new THREE.Vector3(...points[i]), b = new THREE.Vector3(...points[i + 1]);
        const d = b.clone().sub(a), len = d.length();
        const m = links[i];
        m.position.copy(a).addScaledVector(d, 0.5);
        m.scale.set(1, Math.max(len, 1e-6), 1);
        if (len > 1e-9) m.quaternion.setFromUnitVectors(up, d.normalize());
      }
    },
  };
}
const armMeasured = makeChain(0x37474f, 1.0, 0.012);
const armGhost = makeChain(0x42a5f5, 0.35, 0.016);
exo.scene = () => ({ arm: armMeasured.drawn(), ghost: armGhost.drawn(), target: targetMarker.visible ? targetMarker.position.toArray() : null,
  path: pathLine.geometry.drawRange.count, trail: trailCount,
  goal: goalMarker.visible ? goalMarker.position.toArray() : null, goalLabel: $('goal-label').hidden ? null : $('goal-label').textContent,
  gaze: gazeMarker.visible ? gazeMarker.position.toArray() : null, goalLine: goalLine.geometry.drawRange.count });

const targetMarker = new THREE.Mesh(new THREE.SphereGeometry(0.012, 16, 12),
  new THREE.MeshStandardMaterial({ color: 0x2e7d32 }));
targetMarker.visible = false; scene.add(targetMarker);

// the goal another client of the session sends the arm to (a gaze stream, a script):
// a violet octahedron, unlike this page's own green target sphere, with its label beside
// it, a line from the hand to it and (from a gaze tracker) the gaze point behind it
const goalMarker = new THREE.Mesh(new THREE.OctahedronGeometry(0.02),
  new THREE.MeshStandardMaterial({ color: 0x8e24aa, transparent: true, opacity: 0.85 }));
goalMarker.visible = false; scene.add(goalMarker);
const gazeMarker = new THREE.Mesh(new THREE.SphereGeometry(0.008, 12, 8),
  new THREE.MeshStandardMaterial({ color: 0xd81b60, transparent: true, opacity: 0.5 }));
gazeMarker.visible = false; scene.add(gazeMarker);

function makeLine(color, maxPoints) {
  const geo = new THREE.BufferGeometry();
  geo.setAttribute('position', new THREE.BufferAttribute(new Float32Array(maxPoints * 3), 3));
  geo.setDrawRange(0, 0);
  const line = new THREE.Line(geo, new THREE.LineBasicMaterial({ color }));
  line.frustumCulled = false;
  scene.add(line);
  return line;
}
const pathLine = makeLine(0x2e7d32, 512);
const trailLine = makeLine(0xef6c00, TRAIL_POINTS);
const goalLine = makeLine(0x8e24aa, 2);
let trailCount = 0;

function setLine(line, points) {
  const arr = line.geometry.attributes.position.array;
  const n = Math.min(points.length, arr.length / 3);
  for (let i = 0; i < n; i++) arr.set(points[i], 3 * i);
  line.geometry.attributes.position.needsUpdate = true;
  line.geometry.setDrawRange(0, n);
  dirty = true;
}
function pushTrail(p) {
  const attr = trailLine.geometry.attributes.position, arr = attr.array;
  if (trailCount > 0) {
    const k = 3 * (trailCount - 1);
    if (Math.hypot(arr[k] - p[0], arr[k + 1] - p[1], arr[k + 2] - p[2]) < 5e-4) return;
  }
  if (trailCount >= TRAIL_POINTS) { arr.copyWithin(0, 3); trailCount--; }
  arr.set(p, 3 * trailCount); trailCount++;
  attr.needsUpdate = true; trailLine.geometry.setDrawRange(0, trailCount);
}

function showWorkspace(points) {
  if (!points.length) return;
  const geo = new THREE.BufferGeometry();
  geo.setAttribute('position', new THREE.BufferAttribute(new Float32Array(points.flat()), 3));
  const cloud = new THREE.Points(geo, new THREE.PointsMaterial({ color: 0x7e57c2, size: 0.008, transparent: true,
    opacity: 0.18, depthWrite: false }));
  scene.add(cloud);
}

// the goal's label follows its marker on the screen
function placeGoalLabel() {
  const lab = $('goal-label');
  if (!goalMarker.visible) { lab.hidden = true; return; }
  const v = goalMarker.position.clone().project(camera);
  const w = renderer.domElement.clientWidth || view.clientWidth, h = renderer.domElement.clientHeight || view.clientHeight;
  lab.style.left = `${((v.x + 1) / 2) * w}px`; lab.style.top = `${((1 - v.y) / 2) * h}px`;
  lab.hidden = v.z > 1;   // behind the camera
}

function showGoal(g, hand) {
  const key = JSON.stringify(g || null);
  if (key !== exo.goalKey) {
    exo.goalKey = key; exo.goal = g || null;
    const drawn = !!(g && g.hand);
    goalMarker.visible = drawn; gazeMarker.visible = drawn && !!g.gaze;
    if (drawn) goalMarker.position.set(...g.hand);
    if (gazeMarker.visible) gazeMarker.position.set(...g.gaze);
    $('goal-label').textContent = g ? `${g.label} · ${g.by}` : '';
    const ro = $('goal-readout');
    ro.hidden = !g;
    ro.textContent = g ? `going for: ${g.label}` + (g.hand ? ` at ${g.hand.map((v) => v.toFixed(3)).join(' ')} m` : '')
      + ` (q ${g.q_deg.map((v) => v.toFixed(1)).join(' ')} deg), sent by ${g.by}` : '';
    dirty = true;
  }
  if (goalMarker.visible && hand) setLine(goalLine, [hand, exo.goal.hand]);
  else if (goalLine.geometry.drawRange.count) { goalLine.geometry.setDrawRange(0, 0); dirty = true; }
}

function renderLoop() {
  if (dirty && !exo.pause3d) {
    const t0 = performance.now();
    placeGoalLabel();
    renderer.render(scene, camera);
    exo.renderMs = performance.now() - t0;
    dirty = false;
    if (exo.tel) {
      exo.drawnT = exo.tel.t; exo.drawnSeq = exo.tel.seq; exo.framesDrawn++;
      // benchmarks: report each drawn frame's board time; the server compares it with its newest
      if (exo.reportDrawn && exo.ws.readyState === 1) exo.ws.send(JSON.stringify({ cmd: 'drawn', t: exo.tel.t }));
    }
  }
  requestAnimationFrame(renderLoop);
}

// ------------------------------------------------------------- cursor pick
// The pick plane passes through the measured hand, perpendicular to the camera's
// viewing direction, moved along that normal by the depth field (mm).
const raycaster = new THREE.Raycaster();
function pickPlane() {
  const n = new THREE.Vector3(); camera.getWorldDirection(n);
  const p = exo.tel && exo.tel.hand ? new THREE.Vector3(...exo.tel.hand) : controls.target.clone();
  p.addScaledVector(n, (parseFloat($('pick-depth').value) || 0) / 1000);
  return { n, p };
}
function pickAt(clientX, clientY) {
  const r = renderer.domElement.getBoundingClientRect();
  const ndc = new THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  const { n, p } = pickPlane();
  const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(n, p);
  const hit = new THREE.Vector3();
  return raycaster.ray.intersectPlane(plane, hit) ? hit.toArray() : null;
}
// the pick plane drawn while picking: a translucent square around the hand
const planeMesh = new THREE.Mesh(new THREE.PlaneGeometry(0.5, 0.5),
  new THREE.MeshBasicMaterial({ color: 0x26a69a, transparent: true, opacity: 0.12, side: THREE.DoubleSide, depthWrite: false }));
planeMesh.visible = false; scene.add(planeMesh);
function updatePickPlane() {
  planeMesh.visible = $('pick').checked;
  if (!planeMesh.visible) return;
  const { n, p } = pickPlane();
  planeMesh.position.copy(p);
  planeMesh.quaternion.setFromUnitVectors(new THREE.Vector3(0, 0, 1), n);
}
controls.addEventListener('change', updatePickPlane);
$('pick-depth').addEventListener('input', () => { updatePickPlane(); dirty = true; });
// Alt + wheel while picking: move the pick plane along its normal, 10 mm a step
renderer.domElement.addEventListener('wheel', (e) => {
  if (!e.altKey || !$('pick').checked) return;
  e.preventDefault(); e.stopImmediatePropagation();
  $('pick-depth').value = (parseFloat($('pick-depth').value) || 0) + (e.deltaY > 0 ? 10 : -10);
  updatePickPlane(); dirty = true;
}, { capture: true, passive: false });
exo.pickAt = pickAt;
let downAt = null;
renderer.domElement.addEventListener('pointerdown', (e) => { downAt = [e.clientX, e.clientY]; });
renderer.domElement.addEventListener('pointerup', (e) => {
  if (!downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4) return;
  if (!($('pick').checked || e.shiftKey) || !exo.config || !exo.config.reach) return;
  const p = pickAt(e.clientX, e.clientY);
  if (!p) return;
  exo.lastPick = p;
  ['x', 'y', 'z'].forEach((k, i) => { $(k).value = p[i].toFixed(4); });
  planXYZ();
});
$('pick').addEventListener('change', () => { view.classList.toggle('picking', $('pick').checked); updatePickPlane(); dirty = true; });

// ------------------------------------------------------------------ plots
const plots = [];
let plotData = null;
function makePlot(title, labels, colors) {
  const div = document.createElement('div'); $('plots').appendChild(div);
  const series = [{}].concat(labels.map((l, i) => ({ label: l, stroke: colors[i % colors.length], width: 1.5,
    dash: l.includes('ref') ? [6, 4] : undefined })));
  const u = new uPlot({ title, width: plotWidth(), height: 170, series, scales: { x: { time: false } },
    axes: [{ label: 's' }, {}], legend: { live: false } }, [[], ...labels.map(() => [])], div);
  plots.push(u); return u;
}
const plotWidth = () => Math.max(260, Math.floor($('plots').clientWidth / 2) - 8);
new ResizeObserver(() => { for (const u of plots) u.setSize({ width: plotWidth(), height: 170 }); }).observe($('plots'));
const COLORS = ['#1565c0', '#c62828', '#2e7d32', '#6a1b9a', '#ef6c00'];
function setupPlots(cfg) {
  const n = cfg.n;
  plotData = { t: [], q: [...Array(n)].map(() => []), r: [...Array(n)].map(() => []), e: [...Array(n)].map(() => []),
    f: [[], [], []] };
  exo.plots = { joints: [], error: null, force: null };
  for (let j = 0; j < n; j++) exo.plots.joints.push(makePlot(`${j + 1} ${cfg.names[j]} (deg)`, ['measured', 'ref'], ['#37474f', '#1e88e5']));
  exo.plots.error = makePlot('error ref - measured (deg)', cfg.names, COLORS);
  exo.plots.force = makePlot('cuff forces (N)', ['cuff 1', 'cuff 2', 'cuff 3'], COLORS);
}
let plotsDirty = false;
function addSamples(samples, n) {
  if (!plotData) return;
  for (const s of samples) {
    if (plotData.t.length && s[0] <= plotData.t[plotData.t.length - 1]) continue;
    plotData.t.push(s[0]);
    for (let j = 0; j < n; j++) { plotData.q[j].push(s[1 + j]); plotData.r[j].push(s[1 + n + j]); plotData.e[j].push(s[1 + n + j] - s[1 + j]); }
    for (let k = 0; k < 3; k++) plotData.f[k].push(s[1 + 2 * n + k] ?? null);
  }
  const t0 = plotData.t.length ? plotData.t[plotData.t.length - 1] - PLOT_WINDOW : 0;
  let cut = 0; while (cut < plotData.t.length && plotData.t[cut] < t0) cut++;
  if (cut) {
    plotData.t.splice(0, cut);
    for (const arrs of [plotData.q, plotData.r, plotData.e, plotData.f]) for (const a of arrs) a.splice(0, cut);
  }
  plotsDirty = true;
}
function drawPlots() {
  if (plotsDirty && plotData) {
    const t0 = performance.now();
    const n = plotData.q.length;
    for (let j = 0; j < n; j++) exo.plots.joints[j].setData([plotData.t, plotData.q[j], plotData.r[j]]);
    exo.plots.error.setData([plotData.t, ...plotData.e]);
    exo.plots.force.setData([plotData.t, ...plotData.f]);
    exo.plotMs = performance.now() - t0;
    plotsDirty = false;
    exo.plotsDrawnT = plotData.t[plotData.t.length - 1];
  }
  setTimeout(() => requestAnimationFrame(drawPlots), 30);
}

// --------------------------------------------------------------- telemetry
function onHello(m) {
  exo.client = m.client; exo.config = m.config;
  const cfg = m.config;
  if (!plotData) {
    setupPlots(cfg);
    showWorkspace(cfg.workspace);
    const ji = $('joint-inputs');
    for (let j = 0; j < cfg.n; j++) {
      const label = document.createElement('label');
      label.title = `${cfg.names[j]}: ${cfg.q_min[j]} to ${cfg.q_max[j]} deg`;
      label.innerHTML = `q${j + 1} <input id="q${j + 1}" class="num" type="number" step="1" min="${cfg.q_min[j]}" max="${cfg.q_max[j]}">`;
      ji.appendChild(label);
    }
    const b = document.createElement('button'); b.id = 'btn-plan-q'; b.textContent = 'Plan'; b.onclick = planJoints; ji.appendChild(b);
    if (!cfg.reach) { ['x', 'y', 'z', 'btn-plan-xyz', 'method'].forEach((k) => { $(k).disabled = true; }); }
  }
  if (m.last_result) onMotionEnd(m.last_result);
  loadParams(); loadLogs();
}

function onControl(m) {
  exo.you = m.you;
  const c = $('control');
  if (m.you) { c.textContent = 'You control the arm'; c.className = 'control'; }
  else if (m.controller) { c.textContent = `View only: ${m.controller.name} (${m.controller.peer}) controls the arm`; c.className = 'control viewonly'; }
  else { c.textContent = 'View only: nobody controls the arm'; c.className = 'control viewonly'; }
  $('btn-take').hidden = m.you || !!m.controller;
  $('btn-release').hidden = !m.you;
  updateGo();
}

let firstTel = true;
function onTelemetry(m) {
  const t0 = performance.now();
  if (exo.lastMsgAt) exo.msgGap = t0 - exo.lastMsgAt;
  exo.lastMsgAt = t0;
  const prev = exo.tel;
  exo.tel = m;
  const st = $('state');
  st.textContent = m.state; st.className = `state ${m.state}`;
  $('state-doc').textContent = m.state_doc;
  $('estop').hidden = !m.estop;
  const f = $('fault');
  if (m.state === 'FAULT') {
    f.hidden = false; f.textContent = `FAULT: ${m.fault_text || m.faults.join(', ')}`;
    if (!exo.shownFault) { exo.shownFault = true; const t0 = performance.now(); requestAnimationFrame(() => request('shown', { t: m.t, wait_ms: performance.now() - t0 })); }
  } else { f.hidden = true; exo.shownFault = false; }
  const stale = m.age > 0.5;   // s without a frame: the board stopped talking
  $('link').classList.toggle('stale', stale);
  $('link').textContent = (stale ? `NO TELEMETRY for ${m.age.toFixed(1)} s: is the board connected? · ` : '') + `board t ${m.t.toFixed(2)} s · frames ${m.frames} · lost ${m.lost} · last frame ${(m.age * 1000).toFixed(0)} ms ago`
    + ` · queue ${m.queue} · ${m.rate > 1.01 ? `simulator at ${m.rate.toFixed(1)}x` : 'real time'}`
    + (m.recording ? ` · recording ${m.recording}` : '');
  armMeasured.update(m.arm); armGhost.update(m.arm_ref);
  showGoal(m.goal, m.hand);
  if (m.hand) {
    pushTrail(m.hand);
    if (planeMesh.visible) updatePickPlane();
    $('hand-readout').textContent = `hand ${m.hand.map((v) => v.toFixed(3)).join(' ')} m`;
  }
  if (firstTel) {
    firstTel = false;
    if (m.hand) ['x', 'y', 'z'].forEach((k, i) => { $(k).value = m.hand[i].toFixed(3); });
    m.q.forEach((v, j) => { const el = $(`q${j + 1}`); if (el) el.value = v.toFixed(1); });
  }
  if (m.recording !== (prev && prev.recording)) { $('rec-start').disabled = !!m.recording; $('rec-stop').disabled = !m.recording; $('rec-status').textContent = m.recording ? `recording ${m.recording}` : ''; }
  if (!prev || prev.state !== m.state) updateGo();
  addSamples(m.samples, exo.config ? exo.config.n : m.q.length);
  dirty = true;
  exo.telMs = performance.now() - t0;
}

// ------------------------------------------------------------------ events
function addEvent(text, kind) {
  const li = document.createElement('li');
  li.textContent = `${exo.tel ? exo.tel.t.toFixed(2) + ' s ' : ''}${text}`;
  if (kind === 'FAULT') li.className = 'ev-fault';
  const ul = $('events'); ul.prepend(li);
  while (ul.children.length > 40) ul.lastChild.remove();
}

// ---------------------------------------------------------------- planning
function readNumber(id) {
  const el = $(id), v = parseFloat(el.value);
  el.classList.toggle('bad', !Number.isFinite(v));
  return v;
}
function planArgs(target) {
  const d = parseFloat($('duration').value);
  return { target, duration: Number.isFinite(d) && d > 0 ? d : null, method: $('method').value };
}
async function planXYZ() {
  const p = ['x', 'y', 'z'].map(readNumber);
  if (!p.every(Number.isFinite)) { showPlan({ ok: false, error: 'x, y and z must be numbers (m)' }, ['x', 'y', 'z']); return; }
  targetMarker.position.set(...p); targetMarker.visible = true; dirty = true;
  showPlan(await request('plan', planArgs({ p })), ['x', 'y', 'z']);
}
async function planJoints() {
  const n = exo.config.n, ids = [...Array(n)].map((_, j) => `q${j + 1}`);
  const q = ids.map(readNumber);
  if (!q.every(Number.isFinite)) { showPlan({ ok: false, error: 'every joint angle must be a number (deg)' }, ids); return; }
  showPlan(await request('plan', planArgs({ q_deg: q })), ids);
}
function showPlan(r, inputs) {
  const info = $('plan-info');
  exo.plan = r.ok ? r : null;
  for (const id of ['x', 'y', 'z', ...[...Array(exo.config ? exo.config.n : 0)].map((_, j) => `q${j + 1}`)]) $(id).classList.remove('bad');
  if (!r.ok) {
    info.className = 'plan-info bad'; info.textContent = `Not sent: ${r.error}`;
    inputs.forEach((id) => $(id).classList.add('bad'));
    targetMarker.material.color.set(0xc62828);
    setLine(pathLine, []);
  } else {
    info.className = 'plan-info ok';
    const peaks = r.peak_deg_s.map((v, j) => `${exo.config.names[j]} ${v.toFixed(2)} / ${r.v_max_deg_s[j].toFixed(2)} deg/s`).join('\n  ');
    info.textContent = `${r.kind} in ${r.duration.toFixed(2)} s (${r.segments} segment${r.segments > 1 ? 's' : ''})`
      + (r.end_p ? `\nend at ${r.end_p.map((v) => v.toFixed(4)).join(' ')} m` : '')
      + `\nend q ${r.end_q_deg.map((v) => v.toFixed(2)).join(', ')} deg\npeak joint speeds (of max):\n  ${peaks}`;
    targetMarker.material.color.set(0x2e7d32);
    if (r.end_p) { targetMarker.position.set(...r.end_p); targetMarker.visible = true; }
    setLine(pathLine, r.path || []);
  }
  dirty = true;
  updateGo();
}
function updateGo() {
  const st = exo.tel ? exo.tel.state : '';
  $('btn-go').disabled = !(exo.plan && exo.you && st === 'IDLE');   // plans start from rest
}
async function go() {
  if (!exo.plan) return;
  const r = await request('go', { plan_id: exo.plan.plan_id });
  exo.plan = null; updateGo();
  $('motion-info').textContent = r.ok ? `motion ${r.motion_id} sent` : `Not sent: ${r.error}`;
  $('motion-info').style.color = r.ok ? '' : '#c62828';
}
function onMotionEnd(m) {
  $('motion-info').textContent = m.text; $('motion-info').style.color = m.ok ? '' : '#c62828';
  addEvent(m.text, m.ok ? 'MOTION' : 'FAULT');
  exo.lastMotion = m;
  if (m.plot) onMotionPlot(m);
}
function fileUrl(name) {
  const tok = new URLSearchParams(location.search).get('token');
  return `/files/${name}?${tok ? 'token=' + encodeURIComponent(tok) + '&' : ''}v=${Date.now()}`;
}
function onMotionCompare(m) {
  exo.lastCompare = m;
  if (m.plot) { $('compareplot').src = fileUrl(m.plot); $('compare').hidden = false; }
  else if (m.error) addEvent(m.error, 'MOTION');
  loadLogs();
}
function onMotionPlot(m) {
  exo.lastPlot = m;
  if (m.plot) {
    $('afterplot').src = fileUrl(m.plot);
    $('after-text').textContent = `(${m.kind} ${m.id}: ${m.text})`;
    $('after').hidden = false;
  } else if (m.error) addEvent(m.error, 'MOTION');
  loadLogs();
}

// --------------------------------------------------------------- controls
async function control(cmd) {
  const r = await request(cmd);
  if (!r.ok) addEvent(`${cmd}: ${r.error}`, 'FAULT');
  return r;
}
$('btn-stop').onclick = () => control('stop');
$('btn-hold').onclick = () => control('hold');
$('btn-resume').onclick = () => control('resume');
$('btn-clear').onclick = () => control('clear');
$('btn-take').onclick = () => control('take');
$('btn-release').onclick = () => control('release');
$('btn-plan-xyz').onclick = planXYZ;
$('btn-go').onclick = go;
$('btn-view-reset').onclick = () => setView(DEFAULT_VIEW);
$('btn-view-top').onclick = () => setView({ position: [0.15, -0.001, 1.6], target: [0.15, 0, 0.2] });
$('btn-view-front').onclick = () => setView({ position: [0.15, -1.4, 0.3], target: [0.15, 0, 0.3] });
// Stop from the keyboard: Escape everywhere, Space unless typing in a field
document.addEventListener('keydown', (e) => {
  const typing = ['INPUT', 'TEXTAREA', 'SELECT'].includes(document.activeElement && document.activeElement.tagName)
    && !['checkbox', 'button'].includes(document.activeElement.type);
  if (e.key === 'Escape' || (e.key === ' ' && !typing)) { e.preventDefault(); control('stop'); }
  else if (e.key === 'Enter' && typing && ['x', 'y', 'z'].includes(document.activeElement.id)) planXYZ();
});

// -------------------------------------------------------------- parameters
// one row per parameter, one input per joint; the motion parameters first, the
// calibration ones (which the board changes only at rest) folded below; angles
// in degrees (the server converts, exo.units)
const MAIN_PARAMS = ['kp', 'deadband', 'path_tol', 'goal_tol', 'stop_time', 'goal_time', 'force_limit', 'host_timeout_ms', 'telemetry_hz'];
async function loadParams() {
  const r = await request('params');
  if (!r.ok) { $('params-msg').textContent = r.error; return; }
  const rows = new Map();
  for (const p of r.params) { if (!rows.has(p.name)) rows.set(p.name, []); rows.get(p.name).push(p); }
  const names = [...MAIN_PARAMS.filter((n) => rows.has(n)), ...[...rows.keys()].filter((n) => !MAIN_PARAMS.includes(n))];
  const main = document.querySelector('#params tbody'), calib = document.querySelector('#params-calib tbody');
  main.innerHTML = ''; calib.innerHTML = '';
  for (const name of names) {
    const ps = rows.get(name), p0 = ps[0];
    const tr = document.createElement('tr');
    tr.title = p0.doc + (p0.live ? '' : ' (changes only at rest)');
    tr.innerHTML = `<td>${name}</td><td>${p0.unit}</td><td>${+p0.min.toPrecision(4)} .. ${+p0.max.toPrecision(4)}</td>`;
    for (const p of ps) {
      const td = document.createElement('td');
      const input = document.createElement('input');
      input.type = 'number'; input.step = 'any'; input.value = +p.value.toPrecision(5);
      input.dataset.name = name; input.dataset.joint = p.joint === null ? '' : p.joint;
      input.title = p.joint === null ? name : `${name}, joint ${p.joint + 1} (${p.joint_name})`;
      input.addEventListener('change', async () => {
        const v = parseFloat(input.value);
        const res = await request('set_param', { name, joint: p.joint, value: Number.isFinite(v) ? v : input.value });
        const msg = $('params-msg');
        if (res.ok) { input.value = +res.value.toPrecision(6); input.classList.remove('bad'); msg.textContent = `${input.title} = ${+res.value.toPrecision(6)} ${res.unit} (read back from the board)`; msg.style.color = ''; }
        else { input.classList.add('bad'); msg.textContent = res.error; msg.style.color = '#c62828'; }
      });
      td.appendChild(input); tr.appendChild(td);
    }
    (MAIN_PARAMS.includes(name) ? main : calib).appendChild(tr);
  }
}
$('btn-params-reload').onclick = loadParams;
$('btn-params-save').onclick = async () => { const r = await control('save_params'); $('params-msg').textContent = r.ok ? 'saved to EEPROM' : r.error; };
$('btn-params-defaults').onclick = async () => { const r = await control('default_params'); $('params-msg').textContent = r.ok ? 'defaults restored' : r.error; loadParams(); };

// --------------------------------------------------------------- recording
async function loadLogs() {
  const r = await request('logs');
  if (!r.ok) return;
  const tok = new URLSearchParams(location.search).get('token');
  const ul = $('logs'); ul.innerHTML = '';
  for (const f of r.logs) {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = `/files/${f.name}${tok ? '?token=' + encodeURIComponent(tok) : ''}`; a.textContent = f.name; a.download = f.name;
    li.appendChild(a); li.append(` ${(f.bytes / 1024).toFixed(1)} kB`); ul.appendChild(li);
  }
}
$('rec-start').onclick = async () => {
  const r = await control_args('record_start', { name: $('rec-name').value || null });
  $('rec-status').textContent = r.ok ? `recording ${r.log}` : r.error;
};
$('rec-stop').onclick = async () => { const r = await control('record_stop'); $('rec-status').textContent = r.ok ? `saved ${r.log}` : r.error; loadLogs(); };
async function control_args(cmd, args) { const r = await request(cmd, args); if (!r.ok) addEvent(`${cmd}: ${r.error}`, 'FAULT'); return r; }

// ------------------------------------------------------------------- start
setView(DEFAULT_VIEW);
resize();
connect();
renderLoop();
drawPlots();
