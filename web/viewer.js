// OUT/viewer.html's script: plays OUT/rig.glb's animation beside the recording's colour frames
// on one timeline, with the weight curves. pipeline/viewer.py writes the page: the DOM below,
// this file's bundle (web/dist/viewer.bundle.js, `npm run build`), the rig as base64 in
// <script id="rig-glb"> and the frames, times and curves as JSON in <script id="viewer-data">.
// Nothing is fetched: the page's Content-Security-Policy allows no network at all.
//
// Works with any valid glTF: the animation (the first clip) is driven by THREE.AnimationMixer
// at the timeline's time; the default view is an orbit camera framing the scene's bounding box
// at t = 0, looking down -Z at it (the face looks +Z); "sensor view" looks through the file's
// first camera (the recording's colour camera) when it has one.
//
// window.viewerState (read by tests/test_viewer.py): {loaded, error, morphTargets, duration,
// frames, frame, time, playing, sensorCamera, sensorView, renders, background, canvasRect,
// bboxRect}; the rects are in CSS pixels of the page.
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const BACKGROUND = "#1e2227";
const CURVE_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2"];

const state = {
  loaded: false,
  error: null,
  morphTargets: 0,
  duration: 0,
  frames: 0,
  frame: 0,
  time: 0,
  playing: false,
  sensorCamera: false,
  sensorView: false,
  renders: 0,
  background: BACKGROUND,
  canvasRect: null,
  bboxRect: null,
};
window.viewerState = state;

const $ = (id) => document.getElementById(id);

function fail(message) {
  state.error = message;
  $("message").textContent = message;
  $("message").hidden = false;
  console.error(`viewer: ${message}`);
}

function base64Bytes(text) {
  const bin = atob(text.trim());
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return bytes;
}

// --- the data -------------------------------------------------------------------------------

const data = JSON.parse($("viewer-data").textContent);
const times = data.times; // (N,) seconds from 0, the animation's times
const statusOf = { t: "tracked", l: "lost", n: "no_face" };
const N = times.length;
state.frames = N;

/** The timeline position (0..N-1) of the last frame at or before time t. */
function frameAt(t) {
  let lo = 0;
  let hi = N - 1;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (times[mid] <= t + 1e-9) lo = mid;
    else hi = mid - 1;
  }
  return lo;
}

/** The kept colour image for timeline position k (every k-th is kept): the last one at or
 * before it. */
function imageAt(k) {
  return Math.min(Math.floor(k / data.images.every), data.images.positions.length - 1);
}

// --- the 3D view ----------------------------------------------------------------------------

const canvas = $("gl");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
const scene = new THREE.Scene();
scene.background = new THREE.Color(BACKGROUND);
scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.8);
sun.position.set(0.4, 0.6, 1.0);
scene.add(sun);

const orbitCamera = new THREE.PerspectiveCamera(30, data.aspect, 0.01, 100);
scene.add(orbitCamera); // the directional light follows the orbit camera, from above right
orbitCamera.add(sun);
orbitCamera.add(sun.target);
sun.target.position.set(0, 0, -1);
const controls = new OrbitControls(orbitCamera, canvas);
controls.addEventListener("change", () => requestRender());

let mixer = null;
let action = null;
let sensorCamera = null;
let box = null;
let dirty = true;

function requestRender() {
  dirty = true;
}

function activeCamera() {
  return state.sensorView && sensorCamera ? sensorCamera : orbitCamera;
}

function resize() {
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  renderer.setSize(w, h, false);
  orbitCamera.aspect = w / h;
  orbitCamera.updateProjectionMatrix();
  requestRender();
}

/** The page rectangle (CSS px) that the box's corners project to with the active camera. */
function projectedBox() {
  const r = canvas.getBoundingClientRect();
  const cam = activeCamera();
  cam.updateMatrixWorld();
  const b = new THREE.Box3().setFromObject(scene.getObjectByName("__content__") || scene);
  if (b.isEmpty()) return null;
  let x0 = Infinity;
  let y0 = Infinity;
  let x1 = -Infinity;
  let y1 = -Infinity;
  for (let i = 0; i < 8; i++) {
    const p = new THREE.Vector3(
      i & 1 ? b.max.x : b.min.x,
      i & 2 ? b.max.y : b.min.y,
      i & 4 ? b.max.z : b.min.z,
    ).project(cam);
    const x = r.left + ((p.x + 1) / 2) * r.width;
    const y = r.top + ((1 - p.y) / 2) * r.height;
    x0 = Math.min(x0, x);
    y0 = Math.min(y0, y);
    x1 = Math.max(x1, x);
    y1 = Math.max(y1, y);
  }
  return { left: x0, top: y0, right: x1, bottom: y1 };
}

function frameOrbitCamera() {
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const fov = THREE.MathUtils.degToRad(orbitCamera.fov);
  const dist = (1.15 * sphere.radius) / Math.sin(fov / 2);
  orbitCamera.near = dist / 100;
  orbitCamera.far = dist * 100;
  orbitCamera.position.copy(sphere.center).add(new THREE.Vector3(0, 0, dist));
  orbitCamera.lookAt(sphere.center);
  orbitCamera.updateProjectionMatrix();
  controls.target.copy(sphere.center);
  controls.update();
}

/** A lit, non-metallic grey for primitives the file gives no material (glTF's default is a
 * fully metallic white, black without an environment map). */
function fixDefaultMaterials(gltf) {
  const json = gltf.parser.json;
  gltf.scene.traverse((obj) => {
    if (!obj.isMesh) return;
    const a = gltf.parser.associations.get(obj);
    const prim =
      a && a.meshes !== undefined ? json.meshes[a.meshes].primitives[a.primitives] : null;
    if (prim && prim.material === undefined) {
      obj.material = new THREE.MeshStandardMaterial({
        color: 0xd8c3b0,
        metalness: 0,
        roughness: 0.7,
        side: THREE.DoubleSide,
        flatShading: obj.geometry.attributes.normal === undefined,
      });
    }
  });
}

function onLoaded(gltf) {
  gltf.scene.name = "__content__";
  fixDefaultMaterials(gltf);
  scene.add(gltf.scene);
  let targets = 0;
  gltf.scene.traverse((obj) => {
    if (obj.isMesh && obj.morphTargetInfluences) {
      targets = Math.max(targets, obj.morphTargetInfluences.length);
    }
    if (obj.isCamera && !sensorCamera) sensorCamera = obj;
  });
  state.morphTargets = targets;
  state.sensorCamera = sensorCamera !== null;
  const persp = (gltf.parser.json.cameras || [])[0]?.perspective;
  if (sensorCamera && sensorCamera.isPerspectiveCamera && persp && !persp.aspectRatio) {
    sensorCamera.aspect = data.aspect; // glTF: no aspectRatio means the viewport's
    sensorCamera.updateProjectionMatrix();
  }
  $("sensor").disabled = !sensorCamera;
  $("sensor-label").title = sensorCamera
    ? "look through the recording's colour camera"
    : "this rig.glb has no camera";
  if (gltf.animations.length) {
    mixer = new THREE.AnimationMixer(gltf.scene);
    action = mixer.clipAction(gltf.animations[0]);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
    state.duration = gltf.animations[0].duration;
  }
  setTime(times[0]);
  gltf.scene.updateMatrixWorld(true);
  box = new THREE.Box3().setFromObject(gltf.scene);
  if (box.isEmpty()) {
    fail("rig.glb holds nothing to draw (its bounding box is empty)");
    return;
  }
  frameOrbitCamera();
  state.loaded = true;
  seek(0);
}

function setTime(t) {
  if (!mixer) return;
  // A LoopOnce action that reached its end pauses itself; the timeline may go back.
  action.paused = false;
  action.enabled = true;
  mixer.setTime(Math.min(Math.max(t, 0), state.duration));
  requestRender();
}

// --- the curves -----------------------------------------------------------------------------

const curvesCanvas = $("curves");
const PAD = { l: 38, r: 8, t: 8, b: 18 };
let curvesImage = null; // the curves drawn once; each frame only adds the cursor

function curveX(t, w) {
  const t1 = times[N - 1] > 0 ? times[N - 1] : 1;
  return PAD.l + (t / t1) * (w - PAD.l - PAD.r);
}

function drawCurvesOnce() {
  const dpr = window.devicePixelRatio || 1;
  const w = curvesCanvas.clientWidth;
  const h = curvesCanvas.clientHeight;
  curvesCanvas.width = Math.round(w * dpr);
  curvesCanvas.height = Math.round(h * dpr);
  const off = document.createElement("canvas");
  off.width = curvesCanvas.width;
  off.height = curvesCanvas.height;
  const g = off.getContext("2d");
  g.scale(dpr, dpr);
  g.fillStyle = "#fff";
  g.fillRect(0, 0, w, h);
  const y = (v) => PAD.t + (1 - v) * (h - PAD.t - PAD.b);
  g.fillStyle = "rgba(230, 120, 120, 0.3)";
  const dx = Math.max((w - PAD.l - PAD.r) / Math.max(N - 1, 1), 1);
  for (let k = 0; k < N; k++) {
    if (data.status[k] === "t") continue;
    g.fillRect(curveX(times[k], w) - dx / 2, PAD.t, dx, h - PAD.t - PAD.b);
  }
  g.strokeStyle = "#999";
  g.strokeRect(PAD.l, PAD.t, w - PAD.l - PAD.r, h - PAD.t - PAD.b);
  g.fillStyle = "#333";
  g.font = "10px sans-serif";
  g.textAlign = "right";
  for (const v of [0, 0.5, 1]) g.fillText(String(v), PAD.l - 4, y(v) + 3);
  g.textAlign = "left";
  g.fillText("0 s", PAD.l, h - 5);
  g.textAlign = "right";
  g.fillText(`${times[N - 1].toFixed(2)} s`, w - PAD.r, h - 5);
  data.curves.forEach((c, i) => {
    g.strokeStyle = CURVE_COLORS[i % CURVE_COLORS.length];
    for (const [values, dash] of [
      [c.tracked, []],
      [c.true, [5, 4]],
    ]) {
      if (!values) continue;
      g.setLineDash(dash);
      g.lineWidth = 1.4;
      g.beginPath();
      let pen = false;
      for (let k = 0; k < N; k++) {
        const v = values[k];
        if (v === null) {
          pen = false;
          continue;
        }
        const px = curveX(times[k], w);
        if (pen) g.lineTo(px, y(v));
        else g.moveTo(px, y(v));
        pen = true;
      }
      g.stroke();
    }
  });
  g.setLineDash([]);
  curvesImage = off;
}

function drawCursor() {
  if (!curvesImage) return;
  const g = curvesCanvas.getContext("2d");
  const dpr = window.devicePixelRatio || 1;
  g.setTransform(1, 0, 0, 1, 0, 0);
  g.drawImage(curvesImage, 0, 0);
  g.scale(dpr, dpr);
  const x = curveX(state.time, curvesCanvas.clientWidth);
  g.strokeStyle = "#000";
  g.lineWidth = 1;
  g.beginPath();
  g.moveTo(x, PAD.t);
  g.lineTo(x, curvesCanvas.clientHeight - PAD.b);
  g.stroke();
}

function buildLegend() {
  const legend = $("legend");
  data.curves.forEach((c, i) => {
    const item = document.createElement("span");
    item.style.color = CURVE_COLORS[i % CURVE_COLORS.length];
    item.textContent = `${c.name}${c.true ? " (dashed: true)" : ""}`;
    legend.appendChild(item);
  });
  if (!data.curves.length) {
    legend.textContent = "no weight curves: the track has none of the plotted channels";
  }
}

function seekToCurveX(clientX) {
  const r = curvesCanvas.getBoundingClientRect();
  const w = r.width - PAD.l - PAD.r;
  const t = ((clientX - r.left - PAD.l) / w) * times[N - 1];
  seek(frameAt(Math.max(t, 0)));
}

// --- the timeline ---------------------------------------------------------------------------

const scrub = $("scrub");
scrub.max = String(N - 1);
let playStart = null; // [performance.now() ms, timeline time s] when play was pressed

/** Show timeline position k (and time t, default the frame's own time). */
function seek(k, t = times[k]) {
  state.frame = k;
  state.time = t;
  scrub.value = String(k);
  const st = statusOf[data.status[k]] || data.status[k];
  $("readout").textContent =
    `frame ${data.index[k]} (${k + 1} of ${N}), ${t.toFixed(3)} s, ${st.replace("_", " ")}`;
  $("readout").className = `status-${st}`;
  const j = imageAt(k);
  const img = $("color");
  const src = `data:image/jpeg;base64,${data.images.jpeg[j]}`;
  if (img.dataset.j !== String(j)) {
    img.src = src;
    img.dataset.j = String(j);
    $("color-caption").textContent =
      `colour frame ${data.index[data.images.positions[j]]}` +
      (data.images.every > 1 ? ` (1 frame in ${data.images.every} kept)` : "");
  }
  setTime(t);
  drawCursor();
  requestRender();
}

function setPlaying(on) {
  state.playing = on;
  $("play").textContent = on ? "Pause" : "Play";
  if (on) {
    if (state.frame >= N - 1) seek(0);
    playStart = [performance.now(), state.time];
  }
}

function tick(now) {
  if (state.playing) {
    const t = playStart[1] + (now - playStart[0]) / 1000;
    if (t >= times[N - 1]) {
      seek(N - 1);
      setPlaying(false);
    } else {
      seek(frameAt(t), t);
    }
  }
  if (dirty && state.loaded) {
    renderer.render(scene, activeCamera());
    dirty = false;
    state.renders += 1;
    state.bboxRect = projectedBox();
    const r = canvas.getBoundingClientRect();
    state.canvasRect = { left: r.left, top: r.top, right: r.right, bottom: r.bottom };
  }
  requestAnimationFrame(tick);
}

function init() {
  $("play").addEventListener("click", () => setPlaying(!state.playing));
  scrub.addEventListener("input", () => {
    setPlaying(false);
    seek(Number(scrub.value));
  });
  $("sensor").addEventListener("change", (ev) => {
    state.sensorView = ev.target.checked && sensorCamera !== null;
    controls.enabled = !state.sensorView;
    requestRender();
  });
  let dragging = false;
  curvesCanvas.addEventListener("pointerdown", (ev) => {
    dragging = true;
    setPlaying(false);
    seekToCurveX(ev.clientX);
  });
  curvesCanvas.addEventListener("pointermove", (ev) => dragging && seekToCurveX(ev.clientX));
  window.addEventListener("pointerup", () => (dragging = false));
  document.addEventListener("keydown", (ev) => {
    if (ev.target.tagName === "INPUT" && ev.target.type !== "checkbox") return;
    if (ev.key === " ") setPlaying(!state.playing);
    else if (ev.key === "ArrowRight") seek(Math.min(state.frame + 1, N - 1));
    else if (ev.key === "ArrowLeft") seek(Math.max(state.frame - 1, 0));
    else return;
    ev.preventDefault();
  });
  window.addEventListener("resize", () => {
    resize();
    drawCurvesOnce();
    drawCursor();
  });
  buildLegend();
  resize();
  drawCurvesOnce();
  seek(0);
  requestAnimationFrame(tick);
  let bytes;
  try {
    bytes = base64Bytes($("rig-glb").textContent);
  } catch (err) {
    fail(`the embedded rig.glb is not valid base64 (${err.message})`);
    return;
  }
  new GLTFLoader().parse(bytes.buffer, "", onLoaded, (err) =>
    fail(`rig.glb could not be read: ${err && err.message ? err.message : err}`),
  );
}

if (N === 0) fail("the track has no frames");
else init();
