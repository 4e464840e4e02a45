// The swarmtopo dashboard: jobs, one analysis, and an overview, drawn from the REST API.
// No framework and no network beyond the server itself (the page works offline).
"use strict";

const TOPOLOGIES = ["star", "ring", "mesh", "tree", "line", "unknown"];
const STATES = ["queued", "running", "succeeded", "failed", "cancelled"];
const ROLE_COLORS = { central: "#e4572e", frontline: "#4c6ef5", support: "#76b041" };
const TOPO_COLORS = { star: "#e4572e", ring: "#17bebb", mesh: "#4c6ef5", tree: "#76b041", line: "#a05195", unknown: "#999999" };
const view = document.getElementById("view");
let timer = null;

// ---- HTTP, with the bearer token the page asks for when the server wants one ----------------

function token() { return sessionStorage.getItem("swarmtopo-token"); }

async function api(path, options = {}) {
  const headers = Object.assign({}, options.headers || {});
  if (token()) headers["Authorization"] = "Bearer " + token();
  const r = await fetch(path, Object.assign({}, options, { headers }));
  if (r.status === 401) {
    askToken();
    throw new Error("this server needs a token");
  }
  if (!r.ok) {
    let detail = r.statusText;
    try { detail = (await r.json()).detail || detail; } catch (_) { /* not problem+json */ }
    throw new Error(detail);
  }
  return r;
}

async function json(path) { return (await api(path)).json(); }

function askToken() {
  document.getElementById("token-box").hidden = false;
  document.getElementById("token-input").focus();
}

document.getElementById("token-form").addEventListener("submit", (e) => {
  e.preventDefault();
  sessionStorage.setItem("swarmtopo-token", document.getElementById("token-input").value.trim());
  document.getElementById("token-box").hidden = true;
  route();
});

// ---- small helpers -------------------------------------------------------------------------

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "onclick" || k === "onsubmit" || k === "onchange") e[k] = v;
    else if (v !== null && v !== undefined) e.setAttribute(k, v);
  }
  for (const c of children.flat()) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

const SVG = "http://www.w3.org/2000/svg";
function svg(tag, attrs = {}, ...children) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  for (const c of children.flat()) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

function fmtTime(iso) { return iso ? new Date(iso).toLocaleString() : ""; }
function pct(x) { return (100 * x).toFixed(0) + " %"; }
function labelCmp(a, b) {
  const na = Number(a), nb = Number(b);
  if (!isNaN(na) && !isNaN(nb)) return na - nb;
  return String(a).localeCompare(String(b));
}
function show(...nodes) { view.replaceChildren(...nodes); }
function fail(e) { show(el("p", { class: "error" }, String(e.message || e))); }

async function download(path, name) {
  const blob = await (await api(path)).blob();
  const a = el("a", { href: URL.createObjectURL(blob), download: name });
  document.body.append(a);
  a.click();
  a.remove();
}

// ---- jobs view -----------------------------------------------------------------------------

const filters = { state: "", topology: "", since: "", until: "" };

async function jobsView() {
  const form = el("form", { class: "inline", id: "filters" },
    el("label", {}, "State", select("state", STATES)),
    el("label", {}, "Topology", select("topology", TOPOLOGIES)),
    el("label", {}, "Created since", el("input", { type: "datetime-local", name: "since", value: filters.since })),
    el("label", {}, "until", el("input", { type: "datetime-local", name: "until", value: filters.until })),
    el("button", { type: "submit" }, "Filter"));
  form.onsubmit = (e) => {
    e.preventDefault();
    for (const k of Object.keys(filters)) filters[k] = form.elements[k].value;
    route();
  };
  const upload = el("form", { class: "inline", id: "upload-form" },
    el("label", {}, "Recording (track file CSV/NDJSON, or a stereo clip)", el("input", { type: "file", name: "file", id: "upload-file", required: "" })),
    el("label", {}, "Ground truth (truth.json, optional)", el("input", { type: "file", name: "truth", id: "upload-truth" })),
    el("label", {}, "Parameters (JSON, optional)", el("input", { type: "text", name: "params", placeholder: '{"tau": 0.5}', size: 18 })),
    el("button", { type: "submit" }, "Upload and analyse"),
    el("span", { id: "upload-status", class: "muted" }));
  upload.onsubmit = async (e) => {
    e.preventDefault();
    const data = new FormData();
    data.append("file", upload.elements.file.files[0]);
    if (upload.elements.truth.files[0]) data.append("truth", upload.elements.truth.files[0]);
    if (upload.elements.params.value.trim()) data.append("params", upload.elements.params.value.trim());
    const status = document.getElementById("upload-status");
    status.textContent = "uploading…";
    try {
      const job = await (await api("/v1/jobs", { method: "POST", body: data })).json();
      status.textContent = "queued " + job.id;
      refreshJobs();
    } catch (err) {
      status.textContent = String(err.message);
      status.className = "error";
    }
  };
  show(el("h2", {}, "Jobs"),
    el("div", { class: "card" }, el("h3", {}, "New analysis"), upload),
    el("div", { class: "card" }, form),
    el("div", { class: "card" }, el("table", { id: "jobs" },
      el("thead", {}, el("tr", {}, ["Job", "State", "Progress", "Verdict", "Confidence", "Drones", "Duration", "Created", ""].map((h) => el("th", {}, h)))),
      el("tbody"))));
  await refreshJobs();
}

function select(name, options) {
  const s = el("select", { name }, el("option", { value: "" }, "any"),
    options.map((o) => el("option", { value: o }, o)));
  s.value = filters[name];
  return s;
}

async function refreshJobs() {
  const q = new URLSearchParams({ page_size: "100" });
  if (filters.state) q.set("state", filters.state);
  if (filters.topology) q.set("topology", filters.topology);
  if (filters.since) q.set("created_since", new Date(filters.since).toISOString());
  if (filters.until) q.set("created_until", new Date(filters.until).toISOString());
  const page = await json("/v1/jobs?" + q);
  const body = document.querySelector("#jobs tbody");
  if (!body) return;
  body.replaceChildren(...page.items.map(jobRow));
  clearTimeout(timer);
  if (page.items.some((j) => j.state === "queued" || j.state === "running")) {
    timer = setTimeout(() => refreshJobs().catch(fail), 1000);
  }
}

function jobRow(j) {
  const v = j.verdict;
  const actions = el("td");
  if (j.state === "queued" || j.state === "running") {
    actions.append(el("button", { class: "cancel", onclick: async () => { await api(`/v1/jobs/${j.id}/cancel`, { method: "POST" }); refreshJobs(); } }, "Cancel"));
  }
  if (j.state !== "running") {
    actions.append(" ", el("button", { class: "delete", onclick: async () => { await api(`/v1/jobs/${j.id}`, { method: "DELETE" }); refreshJobs(); } }, "Delete"));
  }
  return el("tr", { "data-job": j.id, "data-state": j.state },
    el("td", {}, el("a", { href: `#/jobs/${j.id}` }, j.id)),
    el("td", {}, el("span", { class: "state " + j.state }, j.state), j.error ? el("span", { class: "muted" }, " " + j.error) : ""),
    el("td", {}, el("span", { class: "bar" }, el("span", { style: `width:${(100 * j.progress).toFixed(0)}%` })), " ", j.stage || ""),
    el("td", { class: "topology" }, v ? v.topology : ""),
    el("td", {}, v ? v.confidence.toFixed(2) : ""),
    el("td", {}, j.drones ?? ""),
    el("td", {}, j.duration_s != null ? j.duration_s.toFixed(0) + " s" : ""),
    el("td", {}, fmtTime(j.created_at)),
    actions);
}

// ---- analysis view -------------------------------------------------------------------------

async function jobView(id) {
  const job = await json(`/v1/jobs/${id}`);
  if (job.state !== "succeeded") {
    show(el("h2", {}, "Job ", id), el("div", { class: "card" },
      el("p", {}, "State: ", el("span", { class: "state " + job.state }, job.state), " ", job.stage || "", " ", pct(job.progress)),
      job.error ? el("p", { class: "error" }, job.error) : ""));
    if (!job.state.match(/failed|cancelled/)) timer = setTimeout(() => route(), 1000);
    return;
  }
  const report = await json(`/v1/jobs/${id}/report`);
  const tracks = parseCsv(await (await api(`/v1/jobs/${id}/tracks`)).text());
  const r = report;
  const m = r.graph.metrics;
  const scores = Object.entries(r.verdict.scores).sort((a, b) => b[1] - a[1]);
  const critical = m.critical.length ? m.critical.join(", ") : "none";
  const verdictCard = el("div", { class: "card", id: "verdict-card" },
    el("h3", {}, "Verdict"),
    el("div", { class: "verdict", id: "verdict", style: `color:${TOPO_COLORS[r.verdict.topology]}` }, r.verdict.topology),
    el("p", {}, "confidence ", el("b", { id: "confidence" }, r.verdict.confidence.toFixed(2))),
    el("div", { class: "scores" }, scores.map(([t, s]) => el("div", {},
      el("span", { class: "name" }, t), el("span", { class: "bar" }, el("span", { style: `width:${(100 * s).toFixed(0)}%;background:${TOPO_COLORS[t]}` })), s.toFixed(2)))),
    el("p", {}, "Role pattern ", el("b", {}, "(" + r.pattern.signature.join(", ") + ")"), ` in ${pct(r.pattern.share)} of ${r.pattern.episodes} episodes`),
    el("p", {}, "Critical drones: ", el("b", { id: "critical" }, critical),
      m.most_critical ? ` (losing ${m.most_critical[0]} cuts off ${m.most_critical[1]})` : ""),
    el("p", { class: "muted" }, `${r.input.drones} drones, ${r.input.duration_s.toFixed(0)} s, ${r.input.points} points; per-hop delay ${r.delay.mean_s.toFixed(2)} s`),
    r.notes.map((n) => el("p", { class: "muted" }, "Note: " + n)));
  const links = el("div", { class: "card" }, el("h3", {}, "Downloads"),
    [["report.json", `/v1/jobs/${id}/report`], ["turns.csv", `/v1/jobs/${id}/turns?format=csv`],
     ["graph.json", `/v1/jobs/${id}/graph`], ["tracks.csv", `/v1/jobs/${id}/tracks`]].map(([name, path]) =>
      el("a", { class: "dl", href: path, onclick: (e) => { e.preventDefault(); download(path, `${id}-${name}`); } }, name)));
  const cards = [
    el("h2", {}, "Analysis ", id),
    el("div", { class: "row" }, verdictCard, el("div", { class: "card" }, el("h3", {}, "Communication graph (leader → follower, drawn where the drones flew)"), graphSvg(r, tracks), legend())),
    el("div", { class: "card" }, el("h3", {}, "Turn events (drone × time, by role; shaded: episodes)"), scatterSvg(r)),
    el("div", { class: "row" },
      el("div", { class: "card" }, el("h3", {}, "Trajectories from above, with turn points"), tracksSvg(tracks, r)),
      el("div", { class: "card" }, el("h3", {}, "Topology over time"), segmentsSvg(r), evaluationCard(r))),
    links];
  show(...cards);
}

function legend() {
  return el("div", { class: "legend" }, Object.entries(ROLE_COLORS).map(([k, c]) => el("span", {}, el("i", { style: `background:${c}` }), k)));
}

// Nodes where the drones flew on average (the formation), or on a circle without tracks.
function graphSvg(r, tracks) {
  const W = 420, H = 360, cx = W / 2, cy = H / 2, R = 140, P = 30;
  const nodes = [...r.graph.nodes].sort(labelCmp);
  const pos = {};
  const mean = {};
  for (const n of nodes) {
    const pts = (tracks || {})[n];
    if (pts && pts.length) {
      mean[n] = [pts.reduce((a, p) => a + p[1], 0) / pts.length, pts.reduce((a, p) => a + p[2], 0) / pts.length];
    }
  }
  // Formation offsets: each drone's mean position relative to the swarm's mean, per time.
  const spread = Object.values(mean);
  if (spread.length === nodes.length && nodes.length > 1) {
    const xs = spread.map((p) => p[0]), ys = spread.map((p) => p[1]);
    const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
    const k = Math.min((W - 2 * P) / (x1 - x0 || 1), (H - 2 * P) / (y1 - y0 || 1));
    const ox = (W - (x1 - x0) * k) / 2, oy = (H - (y1 - y0) * k) / 2;
    for (const n of nodes) pos[n] = [ox + (mean[n][0] - x0) * k, H - oy - (mean[n][1] - y0) * k];
  } else {
    nodes.forEach((n, i) => {
      const a = (2 * Math.PI * i) / nodes.length - Math.PI / 2;
      pos[n] = [cx + R * Math.cos(a), cy + R * Math.sin(a)];
    });
  }
  const s = svg("svg", { id: "graph", width: W, height: H, viewBox: `0 0 ${W} ${H}` },
    svg("defs", {}, svg("marker", { id: "arrow", viewBox: "0 0 10 10", refX: 24, refY: 5, markerWidth: 10, markerHeight: 10, markerUnits: "userSpaceOnUse", orient: "auto-start-reverse" },
      svg("path", { d: "M 0 0 L 10 5 L 0 10 z", fill: "#555" }))));
  for (const e of r.graph.edges) {
    const [x1, y1] = pos[e.source], [x2, y2] = pos[e.target];
    s.append(svg("line", { class: "edge", "data-source": e.source, "data-target": e.target, x1, y1, x2, y2,
      stroke: "#555", "stroke-width": 1 + 3 * e.weight, "marker-end": "url(#arrow)", opacity: 0.8 }));
    s.append(svg("text", { x: (x1 + x2) / 2 + 4, y: (y1 + y2) / 2 - 4, "text-anchor": "middle", class: "weight" }, e.weight.toFixed(2)));
  }
  for (const n of nodes) {
    const [x, y] = pos[n];
    const role = r.roles[n] || "";
    s.append(svg("circle", { class: "node", "data-drone": n, cx: x, cy: y, r: 13, fill: ROLE_COLORS[role] || "#bbb", stroke: "#fff", "stroke-width": 2 },
      svg("title", {}, `${n}: ${role}, degree ${r.graph.metrics.degree[n] ?? 0}`)));
    s.append(svg("text", { x, y: y + 4, "text-anchor": "middle", style: "fill:#fff;font-weight:600" }, n));
  }
  return s;
}

// Episodes as the page shows them: runs of turns each within 3 s of the previous one.
function episodes(turns) {
  const ts = turns.map((t) => t.t).sort((a, b) => a - b);
  const out = [];
  for (const t of ts) {
    const last = out[out.length - 1];
    if (last && t - last[1] <= 3) last[1] = t; else out.push([t, t]);
  }
  return out;
}

function scatterSvg(r) {
  const W = 900, H = 40 + 22 * r.graph.nodes.length, L = 40, T = 10, B = 26;
  const drones = [...r.graph.nodes].sort(labelCmp);
  const t0 = 0, t1 = Math.max(r.input.duration_s, ...r.turns.map((t) => t.t), 1);
  const x = (t) => L + ((t - t0) / (t1 - t0)) * (W - L - 10);
  const y = (d) => T + 22 * drones.indexOf(d) + 11;
  const s = svg("svg", { id: "scatter", width: W, height: H, viewBox: `0 0 ${W} ${H}` });
  for (const [a, b] of episodes(r.turns)) {
    s.append(svg("rect", { class: "episode", x: x(a) - 2, y: T, width: Math.max(4, x(b) - x(a) + 4), height: H - T - B, fill: "#eef1f6" }));
  }
  drones.forEach((d) => s.append(svg("text", { x: L - 6, y: y(d) + 4, "text-anchor": "end" }, d)));
  for (let t = 0; t <= t1; t += niceStep(t1)) {
    s.append(svg("text", { x: x(t), y: H - 8, "text-anchor": "middle" }, t.toFixed(0) + " s"));
  }
  for (const t of r.turns) {
    s.append(svg("circle", { class: "turn", "data-drone": t.drone, "data-t": t.t, cx: x(t.t), cy: y(t.drone), r: 4,
      fill: ROLE_COLORS[r.roles[t.drone]] || "#888" }, svg("title", {}, `${t.drone} at ${t.t.toFixed(2)} s, ${t.angle_deg.toFixed(0)}°`)));
  }
  return s;
}

function niceStep(span) {
  const raw = span / 8, p = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((k) => k * p).find((k) => k >= raw);
}

function parseCsv(text) {
  const rows = text.trim().split("\n");
  const head = rows.shift().split(",");
  const [it, iid, ix, iy] = ["t", "id", "x", "y"].map((k) => head.indexOf(k));
  const by = {};
  for (const line of rows) {
    const f = line.split(",");
    (by[f[iid]] = by[f[iid]] || []).push([+f[it], +f[ix], +f[iy]]);
  }
  return by;
}

function tracksSvg(tracks, r) {
  const W = 440, H = 380, P = 20;
  const all = Object.values(tracks).flat();
  if (!all.length) return el("p", { class: "muted" }, "no tracks");
  const xs = all.map((p) => p[1]), ys = all.map((p) => p[2]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const k = Math.min((W - 2 * P) / (x1 - x0 || 1), (H - 2 * P) / (y1 - y0 || 1));
  const X = (v) => P + (v - x0) * k, Y = (v) => H - P - (v - y0) * k;
  const s = svg("svg", { id: "tracks", width: W, height: H, viewBox: `0 0 ${W} ${H}` });
  const ids = Object.keys(tracks).sort(labelCmp);
  ids.forEach((id, i) => {
    const pts = tracks[id];
    const step = Math.max(1, Math.floor(pts.length / 1500));
    const d = pts.filter((_, j) => j % step === 0).map((p) => `${X(p[1]).toFixed(1)},${Y(p[2]).toFixed(1)}`).join(" ");
    s.append(svg("polyline", { points: d, fill: "none", stroke: `hsl(${(360 * i) / ids.length},60%,50%)`, "stroke-width": 1, opacity: 0.7 }));
  });
  for (const t of r.turns) {
    s.append(svg("circle", { class: "turn-point", cx: X(t.x), cy: Y(t.y), r: 2.5, fill: ROLE_COLORS[r.roles[t.drone]] || "#333" }));
  }
  return s;
}

function segmentsSvg(r) {
  const W = 440, H = 60;
  const end = Math.max(...r.segments.map((s) => s.end_s), 1);
  const start = Math.min(...r.segments.map((s) => s.start_s), 0);
  const x = (t) => 10 + ((t - start) / (end - start)) * (W - 20);
  const s = svg("svg", { id: "segments", width: W, height: H, viewBox: `0 0 ${W} ${H}` });
  for (const seg of r.segments) {
    s.append(svg("rect", { class: "segment", x: x(seg.start_s), y: 8, width: Math.max(1, x(seg.end_s) - x(seg.start_s)), height: 24, fill: TOPO_COLORS[seg.topology] }));
    s.append(svg("text", { x: (x(seg.start_s) + x(seg.end_s)) / 2, y: 24, "text-anchor": "middle", style: "fill:#fff;font-weight:600" }, seg.topology));
    s.append(svg("text", { x: x(seg.start_s), y: 48 }, seg.start_s.toFixed(0) + " s"));
  }
  s.append(svg("text", { x: x(end), y: 48, "text-anchor": "end" }, end.toFixed(0) + " s"));
  return s;
}

function evaluationCard(r) {
  const e = r.evaluation;
  if (!e) return el("p", { class: "muted", id: "evaluation" }, "No ground truth was given.");
  return el("div", { id: "evaluation" }, el("h3", {}, "Against the truth"),
    el("p", {}, "Verdict ", el("b", {}, e.verdict_correct ? "right" : "wrong"), ` (truth: ${e.truth_topology})`),
    el("p", {}, `Links: precision ${e.edges.precision.toFixed(2)}, recall ${e.edges.recall.toFixed(2)}, F1 ${e.edges.f1.toFixed(2)}`),
    el("p", {}, `Turns (±2 s): precision ${e.turns.precision.toFixed(2)}, recall ${e.turns.recall.toFixed(2)}, accuracy ${e.turns.accuracy.toFixed(2)}`),
    e.segments ? el("p", {}, `Topology right ${pct(e.segments.agreement)} of the time`) : "");
}

// ---- overview ------------------------------------------------------------------------------

async function overviewView() {
  const stats = await json("/v1/stats?bucket=hour");
  const boxes = (obj, colors, id) => el("div", { class: "row", id }, Object.entries(obj).map(([k, n]) =>
    el("div", { class: "card", "data-key": k, style: "flex:0 1 130px" }, el("div", { class: "muted" }, k),
      el("div", { class: "verdict", style: colors ? `color:${colors[k] || "#333"}` : "" }, String(n)))));
  show(el("h2", {}, "Overview"),
    el("h3", {}, "Jobs by state"), boxes(stats.jobs_by_state, null, "by-state"),
    el("h3", {}, "Verdicts by topology"), boxes(Object.fromEntries(TOPOLOGIES.map((t) => [t, stats.verdicts_by_topology[t] || 0])), TOPO_COLORS, "by-topology"),
    el("div", { class: "card" }, el("h3", {}, "Verdicts per hour"), overTimeSvg(stats.over_time)));
}

function overTimeSvg(buckets) {
  const W = 900, H = 220, L = 30, B = 40;
  const s = svg("svg", { id: "over-time", width: W, height: H, viewBox: `0 0 ${W} ${H}` });
  if (!buckets.length) { s.append(svg("text", { x: 20, y: 30 }, "no jobs yet")); return s; }
  const max = Math.max(...buckets.map((b) => b.jobs), 1);
  const bw = Math.min(60, (W - L - 10) / buckets.length - 6);
  buckets.forEach((b, i) => {
    let y = H - B;
    const x = L + i * (bw + 6);
    const parts = TOPOLOGIES.map((t) => [t, b.by_topology[t] || 0]).concat([["other", b.jobs - Object.values(b.by_topology).reduce((a, c) => a + c, 0)]]);
    for (const [t, n] of parts) {
      if (!n) continue;
      const h = ((H - B - 10) * n) / max;
      y -= h;
      s.append(svg("rect", { class: "bucket", x, y, width: bw, height: h, fill: TOPO_COLORS[t] || "#ccc" }, svg("title", {}, `${t}: ${n}`)));
    }
    s.append(svg("text", { x: x + bw / 2, y: H - B + 14, "text-anchor": "middle" }, new Date(b.start).toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" })));
  });
  return s;
}

// ---- routing -------------------------------------------------------------------------------

async function route() {
  clearTimeout(timer);
  const hash = location.hash || "#/";
  try {
    const m = hash.match(/^#\/jobs\/([^/]+)$/);
    if (m) await jobView(decodeURIComponent(m[1]));
    else if (hash === "#/overview") await overviewView();
    else await jobsView();
  } catch (e) {
    fail(e);
  }
}

window.addEventListener("hashchange", route);
route();
