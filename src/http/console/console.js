// aquadepth operator console: plain JavaScript over this server's API, no framework and
// nothing from outside (the page's Content-Security-Policy forbids it).
"use strict";

const $ = (id) => document.getElementById(id);
const state = { key: sessionStorage.getItem("aquadepth-key") || "", urls: {}, live: null, menus: null, last: null, recorded: [] };

// Matplotlib's inferno at eleven stops: the server's `format=colormap` uses the same map,
// dark at the map's minimum and bright at its maximum.
const INFERNO = ["#000004", "#160b39", "#420a68", "#6a176e", "#932667", "#bc3754",
  "#dd513a", "#f37819", "#fca50a", "#f6d746", "#fcffa4"];

function authHeaders() {
  return state.key ? { Authorization: "Bearer " + state.key } : {};
}

// A problem+json body as one readable line (its `detail`), else the status text.
async function problemText(res) {
  try {
    const p = await res.json();
    if (p && p.detail) return `${p.title || res.status}: ${p.detail}`;
  } catch (_) { /* not JSON */ }
  return `${res.status} ${res.statusText}`;
}

function showError(text) {
  const box = $("error");
  box.textContent = text;
  box.hidden = !text;
}

// Script errors are shown like the server's, not lost in the developer console; the browser
// test reads them back from `window.aquadepthErrors` (Firefox's driver has no log endpoint).
window.aquadepthErrors = [];
window.addEventListener("error", (e) => {
  window.aquadepthErrors.push(String(e.message));
  showError(`script error: ${e.message}`);
});
window.addEventListener("unhandledrejection", (e) => {
  const why = e.reason && e.reason.message ? e.reason.message : String(e.reason);
  window.aquadepthErrors.push(why);
  showError(why);
});

async function api(path, options = {}) {
  const res = await fetch(path, { ...options, headers: { ...authHeaders(), ...(options.headers || {}) } });
  if (res.status === 401) $("key-box").hidden = false;
  if (!res.ok) throw new Error(await problemText(res));
  return res;
}

function setUrl(slot, blob) {
  if (state.urls[slot]) URL.revokeObjectURL(state.urls[slot]);
  state.urls[slot] = blob ? URL.createObjectURL(blob) : "";
  return state.urls[slot];
}

// ---------------------------------------------------------------- status: /readyz, /models
async function refreshStatus() {
  const ready = $("ready");
  try {
    const res = await fetch("/readyz");
    const body = await res.json();
    ready.textContent = body.ready ? "ready" : `${body.phase}: ${body.reasons.join("; ")}`;
    ready.dataset.state = body.ready ? "ready" : "not-ready";
  } catch (e) {
    ready.textContent = "unreachable";
    ready.dataset.state = "not-ready";
  }
  try {
    const res = await api("/models");
    const list = await res.json();
    const models = list.models || [];
    const select = $("model");
    const current = select.value || list.default_model;
    select.replaceChildren();
    const names = [];
    const parts = [];
    for (const m of models) {
      parts.push(m.error ? `${m.name}: ${m.status} (${m.error})` : `${m.name}: ${m.status}`);
      if (m.status === "ready" && !names.includes(m.name)) names.push(m.name);
    }
    if (!names.includes("prior")) names.unshift("prior");
    for (const n of names) select.add(new Option(n, n, false, n === current));
    $("models-state").textContent = parts.join(", ");
  } catch (e) {
    $("models-state").textContent = e.message;
  }
}

// ---------------------------------------------------------------- menus from the server
// Hints shown beside names the page knows; any other name the server offers appears plain.
const HINTS = {
  fusion: "the paper's",
  whitebalance: "the paper's step 2",
  ancuti: "best on voted references",
  ancuti2018: "full fusion, more local contrast",
  seathru: "needs range",
  guided: "default",
  mask: "the UDepth authors', needs a mask",
};

function fillMenu(select, values, preferred) {
  const current = select.value;
  select.replaceChildren();
  for (const v of values) {
    select.add(new Option(HINTS[v] ? `${v} (${HINTS[v]})` : v, v, false, v === (values.includes(current) ? current : preferred)));
  }
  select.disabled = false;
}

// Methods, refinements and points methods are the enums of the server's own OpenAPI document,
// so only values the server accepts can be sent.
async function loadMenus() {
  const res = await api("/openapi.json");
  const schemas = ((await res.json()).components || {}).schemas || {};
  const enumOf = (name) => (schemas[name] && schemas[name].enum) || [];
  const methods = enumOf("Method"), refines = enumOf("Refine"), points = enumOf("PointsMethodName");
  if (!methods.length || !refines.length) throw new Error("the server's OpenAPI document lists no methods");
  fillMenu($("method"), methods, "fusion");
  fillMenu($("refine"), refines, "guided");
  fillMenu($("points-method"), points, points[0]);
  state.menus = { methods, refines, points };
  $("method").dispatchEvent(new Event("change"));
  $("refine").dispatchEvent(new Event("change"));
}

// ---------------------------------------------------------------- upload mode
function serverTiming(res) {
  const out = {};
  for (const part of (res.headers.get("server-timing") || "").split(",")) {
    const m = part.trim().match(/^([\w-]+);dur=([\d.]+)/);
    if (m) out[m[1]] = Number(m[2]);
  }
  return out;
}

function fmt(v) {
  if (!Number.isFinite(v)) return String(v);
  const a = Math.abs(v);
  return a !== 0 && (a < 0.01 || a >= 1000) ? v.toExponential(2) : v.toFixed(3);
}

function drawColorbar(min, max, convention) {
  const canvas = $("colorbar-canvas");
  const ctx = canvas.getContext("2d");
  const grad = ctx.createLinearGradient(0, 0, canvas.width, 0);
  INFERNO.forEach((c, i) => grad.addColorStop(i / (INFERNO.length - 1), c));
  ctx.fillStyle = grad;
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  const metric = convention === "metric";
  // Metric maps grow with distance (dark = near); inverse-relative ones shrink (dark = far).
  $("cb-min").textContent = metric ? `${fmt(min)} m · near` : `${fmt(min)} · far`;
  $("cb-mid").textContent = metric ? `${fmt((min + max) / 2)} m` : fmt((min + max) / 2);
  $("cb-max").textContent = metric ? `${fmt(max)} m · far` : `${fmt(max)} · near`;
  $("cb-unit").textContent = metric
    ? "depth in metres (m), from the range points"
    : "relative inverse depth, unitless (larger = nearer)";
  $("colorbar").hidden = false;
}

function timingTable(enh, dep) {
  const body = $("timings").tBodies[0];
  body.replaceChildren();
  const stages = [...new Set([...Object.keys(enh), ...Object.keys(dep)])];
  for (const s of stages) {
    const tr = body.insertRow();
    tr.insertCell().textContent = s;
    tr.insertCell().textContent = s in enh ? enh[s].toFixed(1) : "";
    tr.insertCell().textContent = s in dep ? dep[s].toFixed(1) : "";
  }
  $("timings").hidden = false;
}

const METRIC_KEYS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog", "delta1", "delta2", "delta3", "valid_pixels"];

function metricsTable(result) {
  const table = $("metrics");
  const head = table.tHead;
  head.replaceChildren();
  const hr = head.insertRow();
  for (const k of ["method", ...METRIC_KEYS]) {
    const th = document.createElement("th");
    th.scope = "col";
    th.textContent = k;
    hr.appendChild(th);
  }
  const body = table.tBodies[0];
  body.replaceChildren();
  for (const r of result.results) {
    const tr = body.insertRow();
    tr.insertCell().textContent = r.method;
    for (const k of METRIC_KEYS) tr.insertCell().textContent = r[k] === undefined ? "" : fmt(r[k]);
  }
  $("metrics-model").textContent = result.model;
  table.hidden = false;
}

// seathru needs the frame's range: exactly one of a depth map, points, or a span.
function rangeRequest(file, type, body) {
  const depth = $("range-depth").files[0];
  const points = $("range-points").files[0];
  const min = $("range-min").value.trim();
  const max = $("range-max").value.trim();
  const q = new URLSearchParams({ method: "seathru", format: "png" });
  if (depth || points) {
    const form = new FormData();
    form.append("image", file);
    if (depth) form.append("depth", depth);
    if (points) form.append("points", points);
    const frame = $("range-points-frame").value.trim();
    if (points && frame) q.set("points_frame", frame);
    return [`/enhance?${q}`, { method: "POST", body: form }];
  }
  if (min) q.set("range_min", min);
  if (max) q.set("range_max", max);
  return [`/enhance?${q}`, { method: "POST", body, headers: { "Content-Type": type } }];
}

// One line a person reads: source, fallback, β_D range and B∞ of the fit.
function fitSummary(header) {
  if (!header) return "";
  try {
    const f = JSON.parse(header);
    const r = (v) => v.map((x) => x.toFixed(2)).join("/");
    const src = f.source.source + (f.source.approximate ? " (approximate)" : "")
      + (f.source.points ? `, ${f.source.points.used} points used, ${f.source.points.rejected} rejected` : "")
      + (f.source.resized_from ? `, map resized from ${f.source.resized_from.join("×")}` : "");
    const beta = f.beta_d.map((b) => `${b[0].toFixed(2)}–${b[1].toFixed(2)}`).join(" / ");
    return `range from ${src}; ${f.range[0].toFixed(1)}–${f.range[1].toFixed(1)} m; B∞ R/G/B ${r(f.b_inf)}; β_D R/G/B ${beta} /m`
      + (f.fallback ? `; fallback: ${f.fallback}` : "");
  } catch (_) {
    return "";
  }
}

// The /depth request of the current inputs, in `format`: multipart when points or a mask go
// with the image, else the raw image.
function depthRequest(file, type, body, format) {
  const method = $("method").value;
  const refine = $("refine").value;
  const points = $("range-points").files[0];
  const q = new URLSearchParams({
    format,
    model: $("model").value,
    // seathru is not a pre-enhancement of the depth model: the depth panel then uses fusion.
    enhance: method === "seathru" ? "fusion" : method,
    refine,
  });
  const mask = refine === "mask" ? $("mask-file").files[0] : null;
  if (refine === "mask" && !mask) throw new Error("refine=mask needs a mask file: pick one under the image.");
  if (!points && !mask) return [`/depth?${q}`, { method: "POST", body, headers: { "Content-Type": type } }];
  const form = new FormData();
  form.append("image", file);
  if (points) {
    form.append("points", points);
    q.set("points_method", $("points-method").value);
    const frame = $("range-points-frame").value.trim();
    if (frame) q.set("points_frame", frame);
  }
  if (mask) form.append("mask", mask);
  return [`/depth?${q}`, { method: "POST", body: form }];
}

// Range points as [{row, column, depth}] from the CSV or JSON file the server was sent (for
// the overlay only: the server's own parse is what the map rests on).
async function readPoints(file) {
  const text = await file.text();
  try {
    const v = JSON.parse(text);
    if (Array.isArray(v)) return v.filter((p) => Number.isFinite(p.row) && Number.isFinite(p.column));
  } catch (_) { /* CSV */ }
  const lines = text.split(/\r?\n/).filter((l) => l.trim());
  const head = lines.shift().split(",").map((h) => h.trim().toLowerCase());
  const [r, c, d] = ["row", "column", "depth"].map((k) => head.indexOf(k));
  return lines.map((l) => l.split(",")).map((f) => ({ row: Number(f[r]), column: Number(f[c]), depth: Number(f[d]) }))
    .filter((p) => Number.isFinite(p.row) && Number.isFinite(p.column));
}

// Dots where the points are, over the depth map (scaled from `points_frame` to the map).
async function drawPoints(file, img) {
  const canvas = $("points-overlay");
  if (!file) { canvas.hidden = true; $("points-toggle-box").hidden = true; return; }
  const points = await readPoints(file);
  const [fw, fh] = ($("range-points-frame").value.trim().match(/^(\d+)[xX×](\d+)$/) || []).slice(1).map(Number);
  const w = img.naturalWidth, h = img.naturalHeight;
  canvas.width = w;
  canvas.height = h;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  const sx = fw ? w / fw : 1, sy = fh ? h / fh : 1;
  const radius = Math.max(2, Math.round(Math.min(w, h) / 160));
  for (const p of points) {
    ctx.beginPath();
    ctx.arc((p.column + 0.5) * sx, (p.row + 0.5) * sy, radius, 0, 2 * Math.PI);
    ctx.fillStyle = "#3cc0c8";
    ctx.strokeStyle = "#002";
    ctx.fill();
    ctx.stroke();
  }
  canvas.dataset.points = String(points.length);
  canvas.hidden = !$("points-toggle").checked;
  $("points-toggle-box").hidden = false;
}

function loaded(img) {
  return img.complete && img.naturalWidth ? Promise.resolve() : new Promise((resolve, reject) => {
    img.onload = () => resolve();
    img.onerror = () => reject(new Error("the browser could not show an answer"));
  });
}

async function runUpload() {
  const file = $("image-file").files[0];
  if (!file) { showError("Pick or drop an image first."); return; }
  if (!state.menus) { showError("The server's methods are not loaded yet (see the status line)."); return; }
  showError("");
  const method = $("method").value;
  const body = await file.arrayBuffer();
  const type = file.type || "application/octet-stream";
  const raw = () => ({ method: "POST", body, headers: { "Content-Type": type } });
  $("run").disabled = true;
  try {
    const seathru = method === "seathru";
    const [enhUrl, enhInit] = seathru
      ? rangeRequest(file, type, body)
      : [`/enhance?method=${encodeURIComponent(method)}&format=png`, raw()];
    const [depUrl, depInit] = depthRequest(file, type, body, "colormap");
    // The original as the server decoded it: browsers show no TIFF (nor always WebP).
    const [orig, enh, dep] = await Promise.all([
      api("/enhance?method=none&format=png", raw()),
      api(enhUrl, enhInit),
      api(depUrl, depInit),
    ]);
    const original = $("img-original");
    original.src = setUrl("original", await orig.blob());
    loaded(original).then(() => {
      $("orig-size").textContent = `(${original.naturalWidth}×${original.naturalHeight})`;
    });
    const enhanced = await enh.blob();
    $("img-enhanced").src = setUrl("enhanced", enhanced);
    $("enh-method").textContent = `(${enh.headers.get("x-enhance-method")})`;
    const fit = fitSummary(enh.headers.get("x-restore-fit"));
    $("restore-fit").textContent = fit;
    $("restore-fit").hidden = !fit;
    const depthImg = $("img-depth");
    depthImg.src = setUrl("depth", await dep.blob());
    const convention = dep.headers.get("x-depth-convention");
    $("depth-model").textContent = `(${dep.headers.get("x-model")}, ${convention})`;
    drawColorbar(Number(dep.headers.get("x-depth-min")), Number(dep.headers.get("x-depth-max")), convention);
    const used = dep.headers.get("x-points-used");
    $("points-info").hidden = used === null;
    if (used !== null) {
      $("points-info").textContent = `${used} points used, ${dep.headers.get("x-points-rejected")} rejected as outliers, `
        + `${dep.headers.get("x-points-dropped")} dropped (${dep.headers.get("x-points-method")})`;
    }
    await loaded(depthImg);
    await drawPoints(used === null ? null : $("range-points").files[0], depthImg);
    timingTable(serverTiming(enh), serverTiming(dep));
    state.last = { file, type, body, method: enh.headers.get("x-enhance-method"), enhanced, metrics: null };
    $("downloads").hidden = false;
    for (const b of document.querySelectorAll("[data-download^='metrics']")) b.disabled = true;
    const gt = $("gt-file").files[0];
    $("metrics").hidden = true;
    if (gt) {
      const form = new FormData();
      form.append("image", file);
      form.append("ground_truth", gt);
      let q = `compare=none,ghe,unsharp,fusion&model=${encodeURIComponent($("model").value)}`;
      const scale = $("gt-scale").value.trim();
      if (scale) q += `&gt_scale=${encodeURIComponent(scale)}`;
      const ev = await api(`/evaluate?${q}`, { method: "POST", body: form });
      const result = await ev.json();
      metricsTable(result);
      state.last.metrics = result;
      for (const b of document.querySelectorAll("[data-download^='metrics']")) b.disabled = false;
    }
  } catch (e) {
    showError(e.message);
  } finally {
    $("run").disabled = false;
  }
}

// ---------------------------------------------------------------- keeping the results
function stemOf(name) {
  return (name || "frame").replace(/\.[^.]*$/, "") || "frame";
}

// What a download button saves: the bytes the API answered (the enhanced frame as it came, the
// depth map asked for again in that format), or the metrics as JSON/CSV.
async function prepareDownload(kind) {
  const last = state.last;
  if (!last) throw new Error("Run an image first.");
  const stem = stemOf(last.file.name);
  if (kind === "enhanced") return { blob: last.enhanced, name: `${stem}-${last.method}.png` };
  if (kind.startsWith("depth-")) {
    const format = kind.slice(6);
    const [url, init] = depthRequest(last.file, last.type, last.body, format);
    const res = await api(url, init);
    const ext = format === "png16" ? "png" : format;
    return { blob: await res.blob(), name: `${stem}-depth.${ext}` };
  }
  if (!last.metrics) throw new Error("No metrics: give a ground-truth file and run again.");
  if (kind === "metrics-json") {
    return { blob: new Blob([JSON.stringify(last.metrics, null, 2)], { type: "application/json" }), name: `${stem}-metrics.json` };
  }
  const rows = [["method", "model", ...METRIC_KEYS].join(",")];
  for (const r of last.metrics.results || [last.metrics]) {
    rows.push([r.method, r.model, ...METRIC_KEYS.map((k) => r[k])].join(","));
  }
  return { blob: new Blob([rows.join("\n") + "\n"], { type: "text/csv" }), name: `${stem}-metrics.csv` };
}

function save(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 60000);
}

// For the browser test: the bytes a download button would save, base64-encoded.
window.aquadepthPrepare = async (kind) => {
  const { blob, name } = await prepareDownload(kind);
  const bytes = new Uint8Array(await blob.arrayBuffer());
  let bin = "";
  for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return { name, base64: btoa(bin) };
};

// A ZIP (stored, no compression: the frames are PNG/JPEG already) of `files` [{name, bytes}].
function zipStore(files) {
  const table = new Uint32Array(256).map((_, n) => {
    let c = n;
    for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
    return c >>> 0;
  });
  const crc32 = (b) => { let c = 0xffffffff; for (const x of b) c = table[(c ^ x) & 0xff] ^ (c >>> 8); return (c ^ 0xffffffff) >>> 0; };
  const enc = new TextEncoder();
  const parts = [], central = [];
  let offset = 0;
  for (const f of files) {
    const name = enc.encode(f.name), crc = crc32(f.bytes), size = f.bytes.length;
    const local = new DataView(new ArrayBuffer(30));
    [[0, 0x04034b50, 4], [4, 20, 2], [14, crc, 4], [18, size, 4], [22, size, 4], [26, name.length, 2]]
      .forEach(([at, v, n]) => (n === 4 ? local.setUint32(at, v, true) : local.setUint16(at, v, true)));
    const dir = new DataView(new ArrayBuffer(46));
    [[0, 0x02014b50, 4], [4, 20, 2], [6, 20, 2], [16, crc, 4], [20, size, 4], [24, size, 4], [28, name.length, 2], [42, offset, 4]]
      .forEach(([at, v, n]) => (n === 4 ? dir.setUint32(at, v, true) : dir.setUint16(at, v, true)));
    parts.push(local, name, f.bytes);
    central.push(dir, name);
    offset += 30 + name.length + size;
  }
  const size = central.reduce((n, p) => n + p.byteLength, 0);
  const end = new DataView(new ArrayBuffer(22));
  [[0, 0x06054b50, 4], [8, files.length, 2], [10, files.length, 2], [12, size, 4], [16, offset, 4]]
    .forEach(([at, v, n]) => (n === 4 ? end.setUint32(at, v, true) : end.setUint16(at, v, true)));
  return new Blob([...parts, ...central, end], { type: "application/zip" });
}

async function saveRecorded() {
  const rec = state.recorded || [];
  const files = [];
  for (const r of rec) files.push({ name: `frame-${String(r.frame).padStart(6, "0")}.${r.ext}`, bytes: new Uint8Array(await r.blob.arrayBuffer()) });
  save(zipStore(files), "aquadepth-live.zip");
}

function setupDrop() {
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    const files = [...e.dataTransfer.files];
    // The first image-looking file is the image; another file is the ground truth.
    const image = files.find((f) => /^image\/(png|jpeg|tiff|webp)$/.test(f.type)) || files[0];
    const gt = files.find((f) => f !== image);
    const put = (input, f) => { const dt = new DataTransfer(); dt.items.add(f); input.files = dt.files; };
    if (image) put($("image-file"), image);
    if (gt) put($("gt-file"), gt);
    if (image) runUpload();
  });
}

// ---------------------------------------------------------------- live mode over /stream
function streamUrl(mode) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const q = new URLSearchParams({ mode });
  const method = $("method").value;
  if (mode === "depth") {
    q.set("format", "colormap");
    q.set("model", $("model").value);
    q.set("enhance", method === "seathru" ? "fusion" : method);
    // Frames carry no mask part: a live stream refines with the image instead.
    q.set("refine", $("refine").value === "mask" ? "guided" : $("refine").value);
  } else {
    q.set("method", method);
    q.set("format", "jpeg");
    // A live seathru stream has only a span to go on (frames carry no depth part).
    if (method === "seathru") {
      q.set("range_min", $("range-min").value.trim() || "1");
      q.set("range_max", $("range-max").value.trim() || "10");
    }
  }
  if (state.key) q.set("access_token", state.key);
  return `${proto}//${location.host}/stream?${q}`;
}

function liveStats(l) {
  $("live-sent").textContent = l.sent;
  $("live-answered").textContent = l.answered;
  $("live-dropped").textContent = l.dropped;
  $("live-failed").textContent = l.failed;
  const now = performance.now();
  l.answerTimes = l.answerTimes.filter((t) => now - t < 2000);
  if (l.answerTimes.length > 1) $("live-fps").textContent = (l.answerTimes.length / 2).toFixed(1);
  if (l.latencies.length) {
    const recent = l.latencies.slice(-30);
    const mean = recent.reduce((a, b) => a + b, 0) / recent.length;
    $("live-latency").textContent = `${recent[recent.length - 1].toFixed(0)} (mean ${mean.toFixed(0)})`;
  }
}

function frameSource() {
  const video = $("video-file").files[0];
  const frames = [...$("frames-file").files, ...$("frames-dir").files]
    .filter((f) => /\.(png|jpe?g|webp|tiff?)$/i.test(f.name))
    .sort((a, b) => a.name.localeCompare(b.name, undefined, { numeric: true }));
  if (frames.length) return { kind: "frames", frames };
  if (video) return { kind: "video", video };
  return null;
}

// Show an image file on the canvas; the file's own bytes are what is sent (no re-encoding).
async function showFrame(file, canvas) {
  const bitmap = await createImageBitmap(file);
  canvas.width = bitmap.width;
  canvas.height = bitmap.height;
  canvas.getContext("2d").drawImage(bitmap, 0, 0);
  bitmap.close();
  return file;
}

function canvasBlob(canvas) {
  return new Promise((resolve) => canvas.toBlob(resolve, "image/jpeg", 0.85));
}

function startLive() {
  const source = frameSource();
  if (!source) { showError("Pick a video file or some frames first."); return; }
  showError("");
  const mode = $("live-mode").value;
  const fps = Number($("fps").value);
  const canvas = $("live-canvas");
  const l = { ws: null, sent: 0, answered: 0, dropped: 0, failed: 0, sentAt: new Map(), latencies: [],
    answerTimes: [], pendingMeta: null, timer: null, total: source.kind === "frames" ? source.frames.length : Infinity,
    lastAnswered: -1, finished: false };
  state.live = l;
  state.recorded = [];
  $("record-count").textContent = "0";
  $("record-save").disabled = true;
  const ws = new WebSocket(streamUrl(mode));
  ws.binaryType = "blob";
  l.ws = ws;
  $("live-state").textContent = "connecting";
  $("live-start").disabled = true;
  $("live-stop").disabled = false;

  const finish = (text) => {
    if (l.finished) return;
    l.finished = true;
    clearTimeout(l.timer);
    if (source.kind === "video") $("video").pause();
    $("live-state").textContent = text;
    $("live-start").disabled = false;
    $("live-stop").disabled = true;
    if (ws.readyState === WebSocket.OPEN) ws.close(1000, "done");
  };
  l.finish = finish;

  const send = (blob) => {
    if (ws.readyState !== WebSocket.OPEN) return;
    l.sentAt.set(l.sent, performance.now());
    ws.send(blob);
    l.sent += 1;
    liveStats(l);
  };

  const done = (frame) => {
    // Everything is in when the answer to the last frame sent has arrived.
    if (source.kind === "frames" && l.sent === l.total && frame === l.total - 1) finish("done");
  };

  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const msg = JSON.parse(ev.data);
      l.dropped += msg.dropped || 0;
      if (msg.status) {
        l.failed += 1;
        showError(`frame ${msg.frame}: ${msg.title}: ${msg.detail}`);
        done(msg.frame);
        liveStats(l);
      } else {
        l.pendingMeta = msg;
      }
      return;
    }
    const meta = l.pendingMeta;
    l.pendingMeta = null;
    if (!meta) return;
    l.answered += 1;
    l.lastAnswered = meta.frame;
    const sentAt = l.sentAt.get(meta.frame);
    for (const k of l.sentAt.keys()) if (k <= meta.frame) l.sentAt.delete(k);
    const now = performance.now();
    if (sentAt !== undefined) l.latencies.push(now - sentAt);
    l.answerTimes.push(now);
    $("live-out").src = setUrl("live", ev.data);
    $("live-frame").textContent = `#${meta.frame}`;
    // The last N answers are kept for "Download recorded".
    const keep = Math.max(1, Number($("record-n").value) || 30);
    state.recorded.push({ frame: meta.frame, blob: ev.data, ext: mode === "depth" ? "png" : "jpg" });
    if (state.recorded.length > keep) state.recorded.splice(0, state.recorded.length - keep);
    $("record-count").textContent = state.recorded.length;
    $("record-save").disabled = false;
    liveStats(l);
    done(meta.frame);
  };
  ws.onerror = () => showError("The stream could not be opened or broke (is an API key needed?).");
  ws.onclose = (ev) => finish(ev.code === 1000 || ev.code === 1005 ? (l.finished ? "done" : "closed") : `closed (${ev.code}${ev.reason ? ": " + ev.reason : ""})`);

  ws.onopen = async () => {
    $("live-state").textContent = "streaming";
    const interval = fps > 0 ? 1000 / fps : 0;
    if (source.kind === "frames") {
      let i = 0;
      const next = async () => {
        if (l.finished || i >= source.frames.length) return;
        const file = source.frames[i++];
        send(await showFrame(file, canvas));
        l.timer = setTimeout(next, interval);
      };
      next();
    } else {
      const video = $("video");
      video.src = setUrl("video", source.video);
      video.onended = () => { l.total = l.sent; if (l.lastAnswered >= l.sent - 1) finish("done"); };
      await video.play().catch((e) => showError(`cannot play the video: ${e.message}`));
      const grab = async () => {
        if (l.finished || video.ended) return;
        canvas.width = video.videoWidth || 640;
        canvas.height = video.videoHeight || 480;
        canvas.getContext("2d").drawImage(video, 0, 0, canvas.width, canvas.height);
        // The browser buffering frames would hide latency from the server's latest-frame-wins.
        if (ws.bufferedAmount === 0) send(await canvasBlob(canvas));
        l.timer = setTimeout(grab, interval || 1000 / 30);
      };
      grab();
    }
  };
}

// ---------------------------------------------------------------- camera: /sources
// The browser test reads what was shown back from `window.aquadepthCamera`.
window.aquadepthCamera = { received: 0, last: null };

async function refreshCameras() {
  let list;
  try {
    list = await (await api("/sources")).json();
  } catch (e) {
    showError(e.message);
    return;
  }
  const sources = list.sources || [];
  $("cameras-none").hidden = sources.length > 0;
  $("cameras").hidden = sources.length === 0;
  const body = $("cameras").tBodies[0];
  body.replaceChildren();
  for (const s of sources) {
    const row = body.insertRow();
    const cell = (text) => { const c = row.insertCell(); c.textContent = text; return c; };
    cell(s.name).title = s.url;
    const st = cell(s.state);
    st.dataset.state = s.state;
    st.className = "source-state";
    cell(s.mode === "depth" ? `depth (${s.model || "default model"})` : `enhance (${s.method})`);
    cell(s.width ? `${s.width}×${s.height}` : "–");
    cell(`${s.fps_in.toFixed(1)} / ${s.fps_out.toFixed(1)}`);
    cell(String(s.frames_dropped));
    cell(s.latency_ms == null ? "–" : s.latency_ms.toFixed(0));
    cell(String(s.viewers));
    cell(s.last_error || "").className = "source-error";
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = state.camera && state.camera.name === s.name ? "Watching" : "Watch";
    b.dataset.watch = s.name;
    b.addEventListener("click", () => watchCamera(s.name));
    row.insertCell().append(b);
  }
}

function stopCamera() {
  if (state.camera) {
    state.camera.ws.close();
    state.camera = null;
  }
  $("camera-stop").disabled = true;
  $("camera-name").textContent = "–";
}

function watchCamera(name) {
  stopCamera();
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const q = new URLSearchParams({ format: $("camera-format").value });
  if (state.key) q.set("access_token", state.key);
  const ws = new WebSocket(`${proto}//${location.host}/sources/${encodeURIComponent(name)}/watch?${q}`);
  ws.binaryType = "blob";
  const cam = { name, ws, meta: null, received: 0, skipped: 0 };
  state.camera = cam;
  window.aquadepthCamera = { received: 0, last: null };
  $("camera-name").textContent = name;
  $("camera-stop").disabled = false;
  $("camera-received").textContent = "0";
  $("camera-skipped").textContent = "0";
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      cam.meta = JSON.parse(ev.data);
      return;
    }
    const m = cam.meta;
    cam.meta = null;
    if (!m) return;
    cam.received += 1;
    cam.skipped += m.skipped;
    $("camera-out").src = setUrl("camera", ev.data);
    $("camera-frame").textContent = String(m.frame);
    $("camera-received").textContent = String(cam.received);
    $("camera-skipped").textContent = String(cam.skipped);
    $("camera-latency").textContent = m.latency_ms.toFixed(0);
    $("camera-caption").textContent = `${m.source} · ${m.mode === "depth" ? "depth colour map" : "enhanced"} · ${m.width}×${m.height}`;
    window.aquadepthCamera = { received: cam.received, last: m };
  };
  ws.onclose = (ev) => {
    if (state.camera !== cam) return;
    state.camera = null;
    $("camera-stop").disabled = true;
    if (ev.code !== 1000 && ev.code !== 1005) showError(`watching ${name} ended: ${ev.reason || "connection closed"} (${ev.code})`);
  };
  refreshCameras();
}

// ---------------------------------------------------------------- tabs, keys, wiring
const TABS = ["upload", "live", "camera"];

function selectTab(which) {
  if (state.cameraPoll) clearInterval(state.cameraPoll);
  state.cameraPoll = null;
  if (which === "camera") {
    refreshCameras();
    state.cameraPoll = setInterval(refreshCameras, 2000);
  }
  // The request options do not apply to a source: its --source line fixed them.
  document.querySelector(".controls").hidden = which === "camera";
  for (const name of TABS) {
    const tab = $(`tab-${name}`);
    const on = name === which;
    tab.setAttribute("aria-selected", String(on));
    tab.tabIndex = on ? 0 : -1;
    $(name).hidden = !on;
  }
}

function init() {
  TABS.forEach((name, i) => {
    const tab = $(`tab-${name}`);
    tab.addEventListener("click", () => selectTab(name));
    tab.addEventListener("keydown", (e) => {
      const step = e.key === "ArrowRight" ? 1 : e.key === "ArrowLeft" ? -1 : 0;
      if (!step) return;
      const other = TABS[(i + step + TABS.length) % TABS.length];
      selectTab(other);
      $(`tab-${other}`).focus();
    });
  });
  $("cameras-refresh").addEventListener("click", refreshCameras);
  $("camera-stop").addEventListener("click", stopCamera);
  $("camera-format").addEventListener("change", () => { if (state.camera) watchCamera(state.camera.name); });
  $("run").addEventListener("click", runUpload);
  // With seathru, picking an image waits for Run, as the range file usually comes second.
  // The mask input is there only with refine=mask, and the mask comes second too.
  const showMask = () => { $("mask-input").hidden = $("refine").value !== "mask"; };
  $("refine").addEventListener("change", showMask);
  showMask();
  const waits = () => $("method").value === "seathru" || $("refine").value === "mask";
  $("image-file").addEventListener("change", () => { if (!waits()) runUpload(); });
  $("refresh").addEventListener("click", refreshStatus);
  $("live-start").addEventListener("click", startLive);
  $("live-stop").addEventListener("click", () => state.live && state.live.finish("stopped"));
  $("api-key").value = state.key;
  if (state.key) $("key-box").hidden = false;
  const saveKey = () => {
    state.key = $("api-key").value.trim();
    sessionStorage.setItem("aquadepth-key", state.key);
    refreshStatus();
    menus();
  };
  $("key-save").addEventListener("click", saveKey);
  $("api-key").addEventListener("keydown", (e) => { if (e.key === "Enter") saveKey(); });
  for (const b of document.querySelectorAll("[data-download]")) {
    b.addEventListener("click", async () => {
      try {
        const { blob, name } = await prepareDownload(b.dataset.download);
        save(blob, name);
      } catch (e) {
        showError(e.message);
      }
    });
  }
  $("points-toggle").addEventListener("change", () => {
    $("points-overlay").hidden = !$("points-toggle").checked;
  });
  $("record-save").addEventListener("click", () => saveRecorded().catch((e) => showError(e.message)));
  const menus = () => loadMenus().catch((e) => showError(`cannot load the server's methods: ${e.message}`));
  setupDrop();
  menus();
  refreshStatus();
  setInterval(refreshStatus, 10000);
}

document.addEventListener("DOMContentLoaded", init);
