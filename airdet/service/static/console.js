// airdet console: the live stream, boxing new classes on paused frames, the class list. No external assets.
"use strict";
const params = new URLSearchParams(location.search);
const token = params.get("token") || "";
// a same-origin URL with the token (when the page was opened with one) and any extra query parameters
const q = (url, extra = {}) => {
  const u = new URL(url, location.href);
  if (token) u.searchParams.set("token", token);
  for (const [k, v] of Object.entries(extra)) u.searchParams.set(k, v);
  return u.toString();
};
const auth = token ? { Authorization: "Bearer " + token } : {};
const $ = (id) => document.getElementById(id);

let paused = false, frameBlob = null, box = null, drag = null, shots = [];

function message(text) { $("message").textContent = text || ""; }

async function call(method, url, body) {
  const r = await fetch(q(url), { method, headers: auth, body });
  const data = r.headers.get("content-type")?.includes("json") ? await r.json() : null;
  if (!r.ok) throw new Error((data && data.detail) || r.statusText);
  return data;
}

async function refreshClasses() {
  const { classes } = await call("GET", "classes");
  const list = $("classes");
  list.innerHTML = "";
  for (const c of classes) {
    const li = document.createElement("li");
    li.dataset.name = c.name;
    const neg = c.negatives ? `, ${c.negatives} negative${c.negatives > 1 ? "s" : ""}` : "";
    li.innerHTML = `<b></b> (${c.shots} shot${c.shots > 1 ? "s" : ""}${neg}) <button>remove</button>`;
    li.querySelector("b").textContent = c.name;
    li.querySelector("button").onclick = async () => {
      try { await call("DELETE", "classes/" + encodeURIComponent(c.name)); refreshClasses(); }
      catch (e) { message(e.message); }
    };
    const img = document.createElement("img");
    img.src = q("classes/" + encodeURIComponent(c.name) + "/supports", { t: Date.now() });
    img.alt = "support crops of " + c.name;
    li.appendChild(img);
    list.appendChild(li);
  }
  $("download").href = q("bank");
  // the classes a boxed miss can be added to, the current pick kept
  const pick = $("shot-class"), keep = pick.value;
  pick.innerHTML = "";
  for (const c of classes) pick.add(new Option(c.name, c.name));
  if (classes.some((c) => c.name === keep)) pick.value = keep;
  redraw();
}

// On a paused frame each detection can be marked right (its box on that frame becomes one more shot of its class) or
// wrong (a negative of its class: a region like it that is not it, suppressed from then on).
function markButton(d, frozen, label, cls, route, done) {
  const b = document.createElement("button");
  b.textContent = label;
  b.className = cls;
  b.onclick = async () => {
    const form = new FormData();
    form.append("boxes", JSON.stringify([d.box]));
    form.append("images", frozen, "frame.jpg");
    try {
      const r = await call("POST", "classes/" + encodeURIComponent(d.name) + "/" + route, form);
      message(done(r)); b.disabled = true; refreshClasses();
    } catch (e) { message(e.message); }
  };
  return b;
}

function showDetections(dets, ms, frozen) {
  const list = $("detections");
  list.innerHTML = "";
  for (const d of dets) {
    const li = document.createElement("li");
    li.textContent = `${d.name} ${d.score.toFixed(2)} [${d.box.map((v) => Math.round(v)).join(", ")}] `;
    if (frozen) {
      // adjust: the detection's box onto the frame, to be redrawn tighter and added with "Add as a shot"
      const adjust = document.createElement("button");
      adjust.textContent = "adjust";
      adjust.className = "mark-adjust";
      adjust.onclick = () => { box = d.box.slice(); $("shot-class").value = d.name; redraw(); message(
        `${d.name}: drag a tighter box if this one is loose, then Add as a shot of this class`); };
      li.appendChild(adjust);
      li.appendChild(markButton(d, frozen, "right: add as a shot", "mark-right", "shots",
        (r) => `${d.name}: ${r.shots} shot${r.shots === 1 ? "" : "s"}`));
      li.appendChild(markButton(d, frozen, "wrong: add as a negative", "mark-wrong", "negatives",
        (r) => `${d.name}: ${r.negatives} negative${r.negatives === 1 ? "" : "s"}; ` +
          (r.still_detected ? "the marked box is still detected" : "the marked box is gone")));
    }
    list.appendChild(li);
  }
  const n = `${dets.length} detection${dets.length === 1 ? "" : "s"}`;
  $("status").textContent = frozen ? `paused: ${n} on this frame` : `live: ${n}, ${ms} ms`;
}

// The paused frame's detections: the stream's own for that frame where it is the latest processed one (the JPEG the
// page holds is a re-encoding, which moves scores near the threshold), else a detect call on the image.
async function detectFrozen(blob, seq) {
  if (seq !== undefined) {
    try {
      const latest = await call("GET", "stream/latest");
      if (String(latest.seq) === seq) { showDetections(latest.detections, latest.ms, blob); return; }
    } catch (e) { /* fall back to a detect call */ }
  }
  const form = new FormData();
  form.append("image", blob, "frame.jpg");
  try { const r = await call("POST", "detect", form); showDetections(r.detections, r.ms, blob); }
  catch (e) { showDetections([], 0, blob); }
}

function connect() {
  const events = new EventSource(q("stream"));
  events.onmessage = (e) => {
    const item = JSON.parse(e.data);
    if (!paused) { $("live").src = q("stream/frame.jpg", { seq: item.seq }); showDetections(item.detections, item.ms); }
  };
  events.onerror = () => { $("status").textContent = "stream disconnected, retrying..."; };
}

async function freeze(blob, seq) {
  paused = true;
  frameBlob = blob;
  const url = URL.createObjectURL(blob);
  await new Promise((ok) => { $("live").onload = ok; $("live").src = url; });
  const c = $("draw"), img = $("live");
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  c.style.width = img.clientWidth + "px"; c.style.height = img.clientHeight + "px";
  c.hidden = false; $("adding").hidden = false; box = null; redraw();
  detectFrozen(blob, seq);
}

function redraw() {
  const c = $("draw"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (box) { g.strokeStyle = "#00e000"; g.lineWidth = Math.max(2, c.width / 300); g.strokeRect(box[0], box[1], box[2] - box[0], box[3] - box[1]); }
  $("add-shot").disabled = !box || !$("class-name").value.trim();
  $("add-to-class").disabled = !box || !frameBlob || !$("shot-class").value;
}

function toImage(e) {
  const c = $("draw"), r = c.getBoundingClientRect();
  return [(e.clientX - r.left) * c.width / r.width, (e.clientY - r.top) * c.height / r.height];
}

$("draw").addEventListener("mousedown", (e) => { drag = toImage(e); box = null; });
$("draw").addEventListener("mousemove", (e) => {
  if (!drag) return;
  const [x, y] = toImage(e);
  box = [Math.min(drag[0], x), Math.min(drag[1], y), Math.max(drag[0], x), Math.max(drag[1], y)];
  redraw();
});
window.addEventListener("mouseup", () => { drag = null; if (box && (box[2] - box[0] < 4 || box[3] - box[1] < 4)) box = null; redraw(); });
$("class-name").addEventListener("input", redraw);

$("pause").onclick = async () => {
  try {
    const r = await fetch(q("stream/frame.jpg", { raw: "true" }));
    if (!r.ok) throw new Error("no frame yet");
    freeze(await r.blob(), r.headers.get("X-Frame-Seq") ?? undefined);
  }
  catch (e) { message(e.message); }
};
$("upload").onchange = (e) => { if (e.target.files[0]) freeze(e.target.files[0]); };
$("resume").onclick = () => { paused = false; $("draw").hidden = true; };
$("cancel").onclick = () => { shots = []; paused = false; $("draw").hidden = true; $("adding").hidden = true; updateShots(); };

function updateShots() {
  $("shots").textContent = `${shots.length} shot${shots.length === 1 ? "" : "s"}`;
  $("submit").disabled = shots.length === 0;
  const t = $("shot-thumbs"); t.innerHTML = "";
  for (const s of shots) { const i = document.createElement("img"); i.src = URL.createObjectURL(s.blob); t.appendChild(i); }
}

$("add-shot").onclick = () => {
  shots.push({ blob: frameBlob, box: box.map((v) => Math.round(v * 10) / 10) });
  box = null; redraw(); updateShots(); message("shot added: box the object in another frame, or Add class");
};

// a miss boxed on the paused frame (or a detection's box adjusted) becomes one more shot of the picked class
$("add-to-class").onclick = async () => {
  const name = $("shot-class").value, form = new FormData();
  form.append("boxes", JSON.stringify([box.map((v) => Math.round(v * 10) / 10)]));
  form.append("images", frameBlob, "frame.jpg");
  try {
    const r = await call("POST", "classes/" + encodeURIComponent(name) + "/shots", form);
    message(`${name}: ${r.shots} shot${r.shots === 1 ? "" : "s"}`); box = null; redraw(); refreshClasses();
  } catch (e) { message(e.message); }
};
$("shot-class").onchange = redraw;

$("submit").onclick = async () => {
  const form = new FormData();
  form.append("name", $("class-name").value.trim());
  form.append("boxes", JSON.stringify(shots.map((s) => s.box)));
  shots.forEach((s, i) => form.append("images", s.blob, `shot${i}.jpg`));
  if ($("replace").checked) form.append("replace", "true");
  try {
    await call("POST", "classes", form);
    $("replace").checked = false;
    message(""); shots = []; updateShots(); $("adding").hidden = true; $("draw").hidden = true; paused = false;
    refreshClasses();
  } catch (e) { message(e.message); }
};

// one change back (a wrong "right", "wrong", replace or removal); pressed again, it redoes it
$("undo").onclick = async () => {
  try { const r = await call("POST", "undo"); message(`undone: ${r.undone}`); refreshClasses(); }
  catch (e) { message(e.message); }
};

$("threshold").oninput = (e) => { $("threshold-value").textContent = Number(e.target.value).toFixed(2); };
$("threshold").onchange = async (e) => {
  try { await call("PUT", "settings", JSON.stringify({ score_threshold: Number(e.target.value) })); }
  catch (err) { message(err.message); }
};

$("calibrate").onclick = async () => {
  try {
    const r = await call("POST", "calibrate", JSON.stringify({ view: $("calibrate-view").checked }));
    const shifts = Object.values(r.shifts), stricter = shifts.filter((v) => v > 0).length;
    message(`calibrated on ${r.frames} frame${r.frames === 1 ? "" : "s"}: ${stricter} of ${shifts.length} ` +
      `class${shifts.length === 1 ? "" : "es"} made stricter` +
      (r.warnings && r.warnings.length ? `. Warning: ${r.warnings.join(" ")}` : ""));
    $("calibrated").checked = r.calibrated_scores;
  } catch (e) { message(e.message); }
};
$("calibrated").onchange = async (e) => {
  try { e.target.checked = (await call("PUT", "settings", JSON.stringify({ calibrated_scores: e.target.checked }))).calibrated_scores; }
  catch (err) { message(err.message); e.target.checked = !e.target.checked; }
};

async function pollMetrics() {
  try {
    const m = await call("GET", "metrics");
    $("metrics").textContent = `frames ${m.frames_done}/${m.frames_posted}, dropped ${m.frames_dropped}, ` +
      `${m.detect_ms_mean} ms per detect`;
  } catch (e) { /* the status line shows disconnects */ }
}

(async () => {
  try {
    const s = await call("GET", "settings");
    $("threshold").value = s.score_threshold; $("threshold-value").textContent = s.score_threshold.toFixed(2);
    $("calibrated").checked = s.calibrated_scores;
    await refreshClasses();
  } catch (e) { message(e.message); }
  connect();
  setInterval(pollMetrics, 2000);
})();
