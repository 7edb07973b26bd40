// torchcap viewer: one page, one or several sequences (rows); the world is z-up, metres.
// Data: the JSON in #torchcap-data (torchcap/view/page.py); arrays are gzip+base64 blobs.
"use strict";

const COLOURS = { truth: 0x2f6bff, fitted: 0xe8322b, hull: 0x9a9a9a, cameras: 0x333333, active: 0x3a9a3a };
const TYPES = { int16: Int16Array, uint16: Uint16Array, int32: Int32Array, float32: Float32Array };
const FPS = 10;

async function inflate(entry) {
  const bytes = Uint8Array.from(atob(entry.data), (c) => c.charCodeAt(0));
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
  return new TYPES[entry.dtype](await new Response(stream).arrayBuffer());
}

function lines(points, colour) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(points), 3));
  return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: colour }));
}

function boxEdges(b) { // the 12 edges of an axis-aligned box [x0, y0, z0, x1, y1, z1]
  const c = (i) => [i & 1 ? b[3] : b[0], i & 2 ? b[4] : b[1], i & 4 ? b[5] : b[2]];
  const pts = [];
  for (let i = 0; i < 8; i++) for (const bit of [1, 2, 4]) if (!(i & bit)) pts.push(...c(i), ...c(i | bit));
  return pts;
}

function label(text) { // a camera's name as a sprite that always faces the viewer
  const canvas = document.createElement("canvas");
  const ctx = canvas.getContext("2d");
  ctx.font = "bold 40px sans-serif";
  canvas.width = Math.ceil(ctx.measureText(text).width) + 16;
  canvas.height = 56;
  ctx.font = "bold 40px sans-serif";
  ctx.fillStyle = "rgba(255,255,255,0.8)";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = "#222";
  ctx.fillText(text, 8, 42);
  const material = new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(canvas), depthTest: false,
                                              sizeAttenuation: false }); // the same size on screen at any distance
  const sprite = new THREE.Sprite(material);
  sprite.scale.set(0.035 * canvas.width / canvas.height, 0.035, 1);
  return sprite;
}

class Viewer {
  constructor(data, blobs) {
    this.data = data;
    this.blobs = blobs;
    this.frame = 0;
    this.timer = null;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    document.getElementById("view").appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf4f4f2);
    this.scene.add(new THREE.AmbientLight(0xffffff, 1.2));
    const sun = new THREE.DirectionalLight(0xffffff, 2.0);
    sun.position.set(3, -4, 6);
    this.scene.add(sun);
    const back = new THREE.DirectionalLight(0xffffff, 0.8);
    back.position.set(-4, 3, 2);
    this.scene.add(back);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.05, 200);
    this.camera.up.set(0, 0, 1);
    this.controls = new THREE.OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => this.draw());
    window.addEventListener("resize", () => this.resize());
    this.group = null;
    this.ui();
    this.resize();
  }

  ui() {
    const select = document.getElementById("sequence");
    this.data.sequences.forEach((s, i) => select.add(new Option(s.title, String(i))));
    select.hidden = this.data.sequences.length < 2;
    select.addEventListener("change", () => this.show(Number(select.value), 0));
    this.slider = document.getElementById("slider");
    this.slider.addEventListener("input", () => this.setFrame(Number(this.slider.value)));
    document.getElementById("play").addEventListener("click", () => this.togglePlay());
    document.getElementById("subject").addEventListener("click", () => this.look("subject"));
    document.getElementById("studio").addEventListener("click", () => this.look("studio"));
    for (const box of document.querySelectorAll("#layers input")) {
      box.addEventListener("change", () => this.applyLayers());
    }
    window.addEventListener("keydown", (e) => {
      if (e.target.tagName === "SELECT") return;
      if (e.key === "ArrowRight") this.setFrame(this.frame + 1);
      else if (e.key === "ArrowLeft") this.setFrame(this.frame - 1);
      else if (e.key === " ") { this.togglePlay(); e.preventDefault(); }
    });
    window.addEventListener("hashchange", () => this.fromHash());
  }

  resize() {
    const w = window.innerWidth, h = window.innerHeight;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.draw();
  }

  fromHash() { // #seq=K&frame=N (N a frame number of that sequence)
    const params = new URLSearchParams(location.hash.slice(1));
    const seq = Math.min(Math.max(Number(params.get("seq") || 0), 0), this.data.sequences.length - 1);
    const frames = this.data.sequences[seq].frames;
    const at = frames.indexOf(Number(params.get("frame")));
    this.show(seq, at < 0 ? 0 : at);
  }

  show(index, frame) {
    const s = this.data.sequences[index];
    const blob = (ref) => this.blobs[ref.blob];
    this.seq = { meta: s, faces: blob(s.faces), truth: blob(s.true), fitted: s.fitted ? blob(s.fitted) : null,
                 voxels: blob(s.voxels), frusta: blob(s.frusta), starts: [0] };
    for (const n of s.voxelCounts) this.seq.starts.push(this.seq.starts.at(-1) + n);
    this.seq.vertexCount = s.true.shape[1];
    document.getElementById("sequence").value = String(index);
    document.querySelector('[data-layer="fitted"]').parentElement.hidden = !s.fitted;
    if (this.group) this.scene.remove(this.group);
    this.group = new THREE.Group();
    this.scene.add(this.group);
    this.build(s);
    this.slider.max = String(s.frames.length - 1);
    this.setFrame(frame);
    this.look("subject");
  }

  look(what) { // "subject": close to the dummy at this frame; "studio": the active area and every camera
    const s = this.seq.meta;
    const target = new THREE.Vector3(), eye = new THREE.Vector3();
    let distance;
    if (what === "subject") {
      const n = this.seq.vertexCount, v = this.seq.truth, at = this.frame * n * 3;
      for (let k = 0; k < n; k++) target.add(new THREE.Vector3(v[at + 3 * k], v[at + 3 * k + 1], v[at + 3 * k + 2]));
      target.multiplyScalar(1 / (1000 * n));
      distance = 4.5;
    } else {
      const [x0, y0, z0, x1, y1, z1] = s.active;
      target.set((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2);
      const f = this.seq.frusta, cams = s.cameras.length;
      distance = Math.max(x1 - x0, y1 - y0, z1 - z0);
      for (let c = 0; c < cams; c++) {
        const b = (this.frame * cams + c) * 15;
        const centre = new THREE.Vector3(f[b] / 1000, f[b + 1] / 1000, f[b + 2] / 1000);
        distance = Math.max(distance, 1.6 * centre.distanceTo(target));
      }
    }
    eye.set(0.55, -0.8, 0.35).normalize().multiplyScalar(distance).add(target);
    this.controls.target.copy(target);
    this.camera.position.copy(eye);
    this.controls.update();
    this.draw();
  }

  build(s) {
    const mesh = (colour, behind) => {
      const geometry = new THREE.BufferGeometry();
      geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(this.seq.vertexCount * 3), 3));
      geometry.setIndex(new THREE.BufferAttribute(new Uint32Array(this.seq.faces), 1));
      // the fitted surface yields where the two coincide: red shows where the fit departs from the truth
      const material = new THREE.MeshLambertMaterial({ color: colour, polygonOffset: behind,
                                                       polygonOffsetFactor: 1, polygonOffsetUnits: 4 });
      const m = new THREE.Mesh(geometry, material);
      m.frustumCulled = false;
      this.group.add(m);
      return m;
    };
    this.layers = { truth: [mesh(COLOURS.truth, false)], fitted: this.seq.fitted ? [mesh(COLOURS.fitted, true)] : [],
                    hull: [], cameras: [] };
    const most = Math.max(1, ...s.voxelCounts);
    const cube = new THREE.BoxGeometry(s.voxel, s.voxel, s.voxel);
    const hullMaterial = new THREE.MeshLambertMaterial({ color: COLOURS.hull, transparent: true, opacity: 0.28,
                                                         depthWrite: false });
    this.hull = new THREE.InstancedMesh(cube, hullMaterial, most);
    this.hull.frustumCulled = false;
    this.hull.renderOrder = 1; // after the dummies: they show through
    this.group.add(this.hull);
    this.layers.hull.push(this.hull);
    const active = lines(boxEdges(s.active), COLOURS.active);
    this.group.add(active);
    const floor = new THREE.GridHelper(Math.max(s.active[3] - s.active[0], s.active[4] - s.active[1]), 8,
                                       0xbbbbbb, 0xdddddd);
    floor.rotation.x = Math.PI / 2;
    floor.position.set((s.active[0] + s.active[3]) / 2, (s.active[1] + s.active[4]) / 2, s.active[2]);
    this.group.add(floor);
    this.frustumLines = [];
    this.labels = [];
    s.cameras.forEach((name) => {
      const l = lines(new Array(8 * 2 * 3).fill(0), COLOURS.cameras);
      l.frustumCulled = false;
      const sprite = label(name);
      this.group.add(l, sprite);
      this.layers.cameras.push(l, sprite);
      this.frustumLines.push(l);
      this.labels.push(sprite);
    });
    this.applyLayers();
  }

  applyLayers() {
    for (const box of document.querySelectorAll("#layers input")) {
      for (const object of this.layers[box.dataset.layer] || []) object.visible = box.checked;
    }
    this.draw();
  }

  setFrame(i) {
    const s = this.seq.meta;
    this.frame = Math.min(Math.max(i, 0), s.frames.length - 1);
    this.slider.value = String(this.frame);
    const n = this.seq.vertexCount * 3;
    const place = (object, source) => {
      const position = object.geometry.attributes.position;
      const from = source.subarray(this.frame * n, (this.frame + 1) * n);
      for (let k = 0; k < n; k++) position.array[k] = from[k] / 1000;
      position.needsUpdate = true;
      object.geometry.computeVertexNormals();
    };
    place(this.layers.truth[0], this.seq.truth);
    if (this.seq.fitted) place(this.layers.fitted[0], this.seq.fitted);
    const matrix = new THREE.Matrix4();
    const [ox, oy, oz] = s.origin, v = s.voxel;
    const start = this.seq.starts[this.frame], end = this.seq.starts[this.frame + 1];
    for (let k = start; k < end; k++) {
      const x = this.seq.voxels[3 * k], y = this.seq.voxels[3 * k + 1], z = this.seq.voxels[3 * k + 2];
      matrix.makeTranslation(ox + (x + 0.5) * v, oy + (y + 0.5) * v, oz + (z + 0.5) * v);
      this.hull.setMatrixAt(k - start, matrix);
    }
    this.hull.count = end - start;
    this.hull.instanceMatrix.needsUpdate = true;
    const cams = s.cameras.length;
    this.frustumLines.forEach((l, c) => {
      const base = (this.frame * cams + c) * 15, f = this.seq.frusta;
      const p = (j) => [f[base + 3 * j] / 1000, f[base + 3 * j + 1] / 1000, f[base + 3 * j + 2] / 1000];
      const segments = [[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1]];
      const position = l.geometry.attributes.position;
      position.array.set(segments.flatMap(([a, b]) => [...p(a), ...p(b)]));
      position.needsUpdate = true;
      const [cx, cy, cz] = p(0);
      this.labels[c].position.set(cx, cy, cz + 0.15);
    });
    this.readout();
    this.draw();
  }

  readout() {
    const s = this.seq.meta, parts = [`frame ${s.frames[this.frame]} (${this.frame + 1} of ${s.frames.length})`];
    for (const [name, values] of Object.entries(s.figures)) {
      const v = values[this.frame];
      parts.push(`${name} ${v === null ? "-" : v.toFixed(name.endsWith("mm") ? 1 : 3)}`);
    }
    parts.push(`hull ${s.voxelCounts[this.frame]} boundary voxels of ${Math.round(s.voxel * 1000)} mm`);
    document.getElementById("readout").textContent = parts.join(" \u00b7 ");
  }

  togglePlay() {
    const button = document.getElementById("play");
    if (this.timer) {
      clearInterval(this.timer);
      this.timer = null;
      button.innerHTML = "&#9654;";
      return;
    }
    button.innerHTML = "&#10074;&#10074;";
    this.timer = setInterval(() => this.setFrame((this.frame + 1) % this.seq.meta.frames.length), 1000 / FPS);
  }

  draw() {
    this.renderer.render(this.scene, this.camera);
  }
}

async function main() {
  const status = document.getElementById("status");
  try {
    const data = JSON.parse(document.getElementById("torchcap-data").textContent);
    const blobs = await Promise.all(data.blobs.map(inflate));
    const viewer = new Viewer(data, blobs);
    viewer.fromHash();
    status.textContent = "";
    window.torchcapViewer = viewer; // for tests and the console
    document.body.dataset.ready = "true";
  } catch (err) {
    status.textContent = "torchcap viewer: " + err;
    document.body.dataset.ready = "error";
    throw err;
  }
}

main();
