// The archive's read-only page. It reads the REST API of the service that serves it
// (/v1/... on the same origin, with ETags) and builds every element with the DOM API:
// text from the archive is only ever set as text (textContent, SVG text nodes), never as HTML.
"use strict";

const POLL_MS = 2000;
const SVG = "http://www.w3.org/2000/svg";
const CATEGORY_COLOURS = {
  "Navigation": "#2457a6", "Survival": "#0a7a3e", "Resource Gathering": "#b35c00",
  "Crafting": "#8a2be2", "Fighting": "#b3261e",
};
const PROPOSAL_STATUSES = ["accepted", "learnability_failed", "archive_refused", "judged_out", "compile_failed",
                           "implement_failed", "implemented", "proposed"];

// ---- DOM helpers -------------------------------------------------------------------
function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = String(value);
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, String(value));
  }
  for (const child of children.flat()) {
    if (child === undefined || child === null || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

function svg(tag, attrs, ...children) {
  const node = document.createElementNS(SVG, tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null) continue;
    if (key === "text") node.textContent = String(value);
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, String(value));
  }
  for (const child of children.flat()) if (child) node.append(child);
  return node;
}

function link(hash, text) { return el("a", {href: hash, text}); }
function skillLink(name) { return link(`#/skill/${encodeURIComponent(name)}`, name); }
function fmt(value, digits = 3) { return value === null || value === undefined ? "-" : Number(value).toFixed(digits); }
function when(stamp) { return stamp ? new Date(stamp).toLocaleString() : "-"; }
function firstLine(text) { return (text || "").split("\n")[0].slice(0, 240); }
function show(...nodes) { const view = document.getElementById("view"); view.replaceChildren(...nodes); }
function status(text) { document.getElementById("status").textContent = text; }

// ---- the API, with ETags -----------------------------------------------------------
const cache = new Map();  // path -> {etag, data}

async function api(path) {
  const known = cache.get(path);
  const response = await fetch(`/v1${path}`, {headers: known ? {"If-None-Match": known.etag} : {}});
  if (response.status === 304 && known) return {data: known.data, changed: false};
  if (!response.ok) throw new Error(`${path}: HTTP ${response.status}`);
  const data = await response.json();
  const etag = response.headers.get("ETag");
  if (etag) cache.set(path, {etag, data});
  return {data, changed: true};
}

async function pages(path, limit = 500, most = 5000) {
  // Every item of a paged list (following next_cursor), at most `most`.
  const items = [];
  let cursor = null;
  do {
    const separator = path.includes("?") ? "&" : "?";
    const page = (await api(`${path}${separator}limit=${limit}${cursor ? `&cursor=${encodeURIComponent(cursor)}` : ""}`)).data;
    items.push(...(Array.isArray(page) ? page : page.items));
    cursor = Array.isArray(page) ? null : page.next_cursor;
  } while (cursor && items.length < most);
  return items;
}

// ---- router ------------------------------------------------------------------------
let poller = null;

function route() {
  clearInterval(poller);
  poller = null;
  window.codesharpRendered = null;  // each view says what it rendered once it has (the browser tests read it)
  const [view, ...rest] = location.hash.replace(/^#\/?/, "").split("/");
  const argument = decodeURIComponent(rest.join("/"));
  for (const a of document.querySelectorAll("nav a")) a.classList.toggle("active", a.dataset.view === (view || "skills"));
  const views = {skills: skillsView, skill: skillView, proposals: proposalsView, iterations: iterationsView,
                 "fm-calls": fmCallsView, "fm-call": fmCallView, benchmarks: benchmarksView};
  const render = views[view] || skillsView;
  render(argument).catch((error) => show(el("p", {class: "muted", text: `Could not load: ${error.message}`})));
}

function live(refresh) {
  // Poll `refresh` (which re-renders only when its data changed) while this view is open.
  poller = setInterval(() => refresh().catch((error) => status(`update failed: ${error.message}`)), POLL_MS);
}

// ---- the skill DAG -----------------------------------------------------------------
function levels(nodes, edges) {
  // Each skill's depth in the prerequisite graph: 0 without prerequisites, else 1 + the deepest.
  const prerequisites = new Map(nodes.map((n) => [n.name, []]));
  for (const e of edges) if (prerequisites.has(e.target)) prerequisites.get(e.target).push(e.source);
  const depth = new Map();
  const visit = (name, trail) => {
    if (depth.has(name)) return depth.get(name);
    if (trail.has(name)) return 0;  // a cycle cannot be archived; stay safe regardless
    trail.add(name);
    const below = (prerequisites.get(name) || []).filter((p) => prerequisites.has(p)).map((p) => visit(p, trail));
    trail.delete(name);
    const value = below.length ? 1 + Math.max(...below) : 0;
    depth.set(name, value);
    return value;
  };
  for (const n of nodes) visit(n.name, new Set());
  return depth;
}

function rateColour(rate) {
  if (rate === null || rate === undefined) return "#c4cad1";
  return `hsl(${Math.round(120 * Math.max(0, Math.min(1, rate)))}, 62%, 44%)`;
}

function dagSvg(graph) {
  const depth = levels(graph.nodes, graph.edges);
  const columns = new Map();
  const categories = Object.keys(CATEGORY_COLOURS);
  const order = (n) => [categories.indexOf(n.category) < 0 ? 99 : categories.indexOf(n.category), n.index];
  for (const n of [...graph.nodes].sort((a, b) => order(a)[0] - order(b)[0] || order(a)[1] - order(b)[1])) {
    const level = depth.get(n.name);
    if (!columns.has(level)) columns.set(level, []);
    columns.get(level).push(n);
  }
  const COLUMN = 190, ROW = 26, TOP = 30, LEFT = 24;
  const where = new Map();
  for (const [level, column] of columns) column.forEach((n, row) => where.set(n.name, [LEFT + level * COLUMN, TOP + row * ROW]));
  const height = TOP + ROW * Math.max(1, ...[...columns.values()].map((c) => c.length));
  const width = LEFT + COLUMN * Math.max(1, columns.size) + 60;
  const maxComplexity = Math.max(1, ...graph.nodes.map((n) => n.complexity || 0));
  const root = svg("svg", {width, height, viewBox: `0 0 ${width} ${height}`, role: "img",
                           "aria-label": `skill graph of ${graph.nodes.length} skills`});
  for (const level of columns.keys()) root.append(svg("text", {class: "level", x: LEFT + level * COLUMN - 8, y: 14,
                                                               text: `level ${level}`}));
  const lines = svg("g", {class: "edges"});
  const touching = new Map();  // skill -> the edges into and out of it (highlighted on hover)
  for (const e of graph.edges) {
    const from = where.get(e.source), to = where.get(e.target);
    if (!from || !to) continue;
    const line = svg("line", {x1: from[0], y1: from[1], x2: to[0], y2: to[1], "data-source": e.source, "data-target": e.target});
    for (const end of [e.source, e.target]) (touching.get(end) || touching.set(end, []).get(end)).push(line);
    lines.append(line);
  }
  root.append(lines);
  for (const n of graph.nodes) {
    const [x, y] = where.get(n.name);
    const radius = 4 + 6 * Math.sqrt((n.complexity || 0) / maxComplexity);
    const open = () => { location.hash = `#/skill/${encodeURIComponent(n.name)}`; };
    const hot = (on) => { for (const line of touching.get(n.name) || []) line.classList.toggle("hot", on); };
    root.append(svg("g", {class: "node", "data-name": n.name, tabindex: 0, transform: `translate(${x},${y})`,
                          onclick: open, onkeydown: (event) => { if (event.key === "Enter") open(); },
                          onmouseenter: () => hot(true), onmouseleave: () => hot(false), onfocus: () => hot(true),
                          onblur: () => hot(false)},
      svg("title", {text: `${n.name} (${n.category}) success rate ${fmt(n.success_rate)}, complexity ${fmt(n.complexity, 1)}`}),
      svg("circle", {r: radius.toFixed(1), fill: rateColour(n.success_rate),
                     stroke: CATEGORY_COLOURS[n.category] || "#555", "stroke-width": 2}),
      svg("text", {x: radius + 4, y: 4, text: n.name})));
  }
  return root;
}

async function skillsView() {
  const started = performance.now();
  const box = el("div", {class: "dag"});
  const heading = el("h2");
  const legend = el("div", {class: "legend"},
    Object.entries(CATEGORY_COLOURS).map(([name, colour]) => {
      const item = el("span", {text: name});
      item.style.color = colour;
      return item;
    }),
    el("em", {text: "ring: category; fill: success rate (grey: not measured yet); size: complexity C(σ)"}));
  show(heading, legend, box);
  const draw = async (first) => {
    const {data, changed} = await api("/graph");
    if (!changed && !first) return;
    heading.textContent = `Skill DAG: ${data.nodes.length} skills, ${data.edges.length} prerequisite edges`;
    box.replaceChildren(dagSvg(data));
    status(`updated ${new Date().toLocaleTimeString()}`);
    window.codesharpRendered = {view: "skills", skills: data.nodes.length, ms: performance.now() - started};
  };
  await draw(true);
  live(() => draw(false));
}

// ---- one skill ---------------------------------------------------------------------
const PY_KEYWORDS = new Set(["and", "as", "class", "def", "elif", "else", "False", "for", "from", "if", "import", "in",
                             "is", "lambda", "None", "not", "or", "pass", "return", "self", "True", "while", "with"]);

function highlighted(code) {
  // Python source as text spans by token kind (strings, comments, numbers, keywords, calls).
  const pre = el("pre", {class: "code"});
  const token = /("""[\s\S]*?"""|'''[\s\S]*?'''|"(?:\\.|[^"\\\n])*"|'(?:\\.|[^'\\\n])*'|#[^\n]*|\b\d+(?:\.\d+)?\b|\b[A-Za-z_]\w*\b)/g;
  let last = 0;
  for (const match of code.matchAll(token)) {
    if (match.index > last) pre.append(document.createTextNode(code.slice(last, match.index)));
    const text = match[0];
    let kind = null;
    if (text.startsWith("#")) kind = "com";
    else if (/^['"]/.test(text)) kind = "str";
    else if (/^\d/.test(text)) kind = "num";
    else if (PY_KEYWORDS.has(text)) kind = "kw";
    else if (code[match.index + text.length] === "(") kind = "call";
    pre.append(kind ? el("span", {class: `tok-${kind}`, text}) : document.createTextNode(text));
    last = match.index + text.length;
  }
  pre.append(document.createTextNode(code.slice(last)));
  return pre;
}

function lineChart(points, label) {
  // points: [[x, y]], y from 0 (to 1, or more when a value is above 1); an SVG polyline with its axes' ranges.
  const W = 560, H = 160, P = 28;
  const chart = svg("svg", {class: "chart", width: W, height: H, viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": label});
  if (!points.length) {
    chart.append(svg("text", {x: P, y: H / 2, text: "no measurements yet"}));
    return chart;
  }
  const xs = points.map((p) => p[0]), top = Math.max(1, ...points.map((p) => p[1]));
  const low = Math.min(...xs), high = Math.max(...xs), span = high - low || 1;
  const x = (v) => P + (W - 2 * P) * (v - low) / span, y = (v) => H - P - (H - 2 * P) * v / top;
  chart.append(svg("line", {class: "axis", x1: P, y1: H - P, x2: W - P, y2: H - P}),
               svg("line", {class: "axis", x1: P, y1: P, x2: P, y2: H - P}),
               svg("text", {x: 2, y: y(top) + 4, text: String(top)}), svg("text", {x: 2, y: y(0) + 4, text: "0"}),
               svg("text", {x: P, y: H - 8, text: String(low)}), svg("text", {x: W - P - 60, y: H - 8, text: String(high)}),
               svg("polyline", {points: points.map((p) => `${x(p[0]).toFixed(1)},${y(p[1]).toFixed(1)}`).join(" ")}));
  return chart;
}

function facts(pairs) {
  return el("dl", {class: "facts"}, pairs.flatMap(([term, value]) => [el("dt", {text: term}), el("dd", {}, value)]));
}

async function skillView(name) {
  const [{data: skill}, {data: versions}, {data: graph}, history] = await Promise.all([
    api(`/skills/${encodeURIComponent(name)}`), api(`/skills/${encodeURIComponent(name)}/versions`), api("/graph"),
    pages(`/skills/${encodeURIComponent(name)}/success-rates`)]);
  const dependants = graph.edges.filter((e) => e.source === name).map((e) => e.target);
  const prerequisites = graph.edges.filter((e) => e.target === name).sort((a, b) => a.position - b.position).map((e) => e.source);
  const list = (names) => names.length ? names.flatMap((n, i) => (i ? [", ", skillLink(n)] : [skillLink(n)])) : "none";
  show(
    el("h2", {text: `${skill.name} (${skill.category})`}),
    facts([["description", skill.description || "-"], ["index", skill.index], ["iteration", skill.iteration],
           ["elite version", skill.version], ["success rate", fmt(skill.success_rate)],
           ["success condition", el("code", {text: skill.success_condition})],
           ["prerequisites", list(prerequisites)], ["dependants", list([...new Set(dependants)])],
           ["quarantined", skill.quarantine_reason || "no"]]),
    el("h3", {text: "Success rate over training (env steps)"}),
    lineChart(history.map((r) => [r.env_step, r.value]), `success rate history of ${skill.name}`),
    el("h3", {text: "Pseudo-code"}), el("pre", {class: "wrap", text: skill.pseudo_code || ""}),
    el("h3", {text: "Code of the elite version"}), highlighted(skill.code || ""),
    el("h3", {text: "Versions"}),
    el("table", {}, el("tr", {}, ["version", "origin", "mutation heuristic", "success rate", "elite", "quarantine", "created"]
                                   .map((h) => el("th", {text: h}))),
       versions.map((v) => el("tr", {}, el("td", {text: v.number}), el("td", {text: v.origin}),
                              el("td", {text: v.mutation_heuristic || "-"}), el("td", {class: "num", text: fmt(v.success_rate)}),
                              el("td", {text: v.is_elite ? "yes" : ""}), el("td", {text: v.quarantine_reason || ""}),
                              el("td", {text: when(v.created_at)})))));
  window.codesharpRendered = {view: "skill", name};
}

// ---- proposals, iterations, FM calls, benchmarks -------------------------------------
function table(headers, rows) {
  return el("table", {}, el("tr", {}, headers.map((h) => el("th", {text: h}))), rows);
}

async function proposalsView(filter) {
  const wanted = PROPOSAL_STATUSES.includes(filter) ? filter : "";
  const filters = el("div", {class: "filters"}, link("#/proposals", "all"),
                     PROPOSAL_STATUSES.map((s) => link(`#/proposals/${s}`, s.replace("_", " "))));
  for (const a of filters.querySelectorAll("a")) a.classList.toggle("active", a.getAttribute("href") === `#/proposals${wanted ? "/" + wanted : ""}`);
  const body = el("div");
  show(el("h2", {text: "Proposals"}), filters, body);
  const draw = async (first) => {
    const {data, changed} = await api(`/proposals?order=desc&limit=200${wanted ? `&status=${wanted}` : ""}`);
    if (!changed && !first) return;
    body.replaceChildren(table(["iteration", "name", "category", "status", "learnability", "why"],
      data.items.map((p) => el("tr", {},
        el("td", {class: "num", text: p.iteration}), el("td", {}, p.skill ? skillLink(p.skill) : p.name),
        el("td", {text: p.category}), el("td", {class: `status-${p.status}`, text: p.status.replace("_", " ")}),
        el("td", {class: "num", text: fmt(p.learnability_rate)}),
        el("td", {text: firstLine(p.reason || p.error || "")})))));
    window.codesharpRendered = {view: "proposals", rows: data.items.length};
  };
  await draw(true);
  live(() => draw(false));
}

function seconds(from, to) {
  return from && to ? ((new Date(to) - new Date(from)) / 1000).toFixed(1) : "-";
}

async function iterationsView() {
  const body = el("div");
  show(el("h2", {text: "Iterations"}), body);
  const draw = async (first) => {
    const {data, changed} = await api("/iterations?limit=500");
    if (!changed && !first) return;
    body.replaceChildren(table(["iteration", "phase", "status", "started", "finished", "seconds"],
      data.items.map((i) => el("tr", {}, el("td", {class: "num", text: i.number}), el("td", {text: i.phase}),
                               el("td", {text: i.status}), el("td", {text: when(i.started_at)}),
                               el("td", {text: when(i.finished_at)}),
                               el("td", {class: "num", text: seconds(i.started_at, i.finished_at || i.updated_at)})))));
  };
  await draw(true);
  live(() => draw(false));
}

async function fmCallsView() {
  const body = el("div");
  show(el("h2", {text: "FM calls (newest last)"}), body);
  const calls = await pages("/fm-calls", 500, 2000);
  body.replaceChildren(table(["id", "iteration", "role", "model", "latency s", "tokens in/out", "cache hit", "error"],
    calls.slice(-500).map((c) => el("tr", {}, el("td", {}, link(`#/fm-call/${c.id}`, c.id)),
      el("td", {class: "num", text: c.iteration ?? "-"}), el("td", {text: c.role}), el("td", {text: c.model}),
      el("td", {class: "num", text: fmt(c.latency_s, 2)}), el("td", {class: "num", text: `${c.tokens_in ?? "-"} / ${c.tokens_out ?? "-"}`}),
      el("td", {text: c.cache_hit ? "yes" : ""}), el("td", {text: firstLine(c.error || "")})))));
}

async function fmCallView(id) {
  const calls = await pages("/fm-calls", 500, 5000);
  const call = calls.find((c) => String(c.id) === id);
  if (!call) return show(el("p", {text: `No FM call ${id}.`}));
  show(el("h2", {text: `FM call ${call.id}: ${call.role}`}),
       facts([["model", call.model], ["iteration", call.iteration ?? "-"], ["latency", `${fmt(call.latency_s, 2)} s`],
              ["tokens", `${call.tokens_in ?? "-"} in, ${call.tokens_out ?? "-"} out`], ["cache hit", call.cache_hit ? "yes" : "no"],
              ["when", when(call.created_at)]]),
       el("h3", {text: "Request"}), el("pre", {class: "wrap", text: JSON.stringify(call.request, null, 2)}),
       el("h3", {text: "Reasoning"}), el("pre", {class: "wrap", text: call.reasoning || "-"}),
       el("h3", {text: "Response"}), el("pre", {class: "wrap", text: call.response || call.error || ""}));
}

async function benchmarksView() {
  const body = el("div");
  show(el("h2", {text: "Benchmark scores"}), body);
  const draw = async (first) => {
    const {data, changed} = await api("/evaluations?limit=500");
    if (!changed && !first) return;
    if (!data.items.length) return body.replaceChildren(el("p", {class: "muted", text: "No evaluations in the archive yet."}));
    const byBenchmark = new Map();
    for (const e of data.items) (byBenchmark.get(e.benchmark) || byBenchmark.set(e.benchmark, []).get(e.benchmark)).push(e);
    body.replaceChildren(...[...byBenchmark].flatMap(([name, records]) => [
      el("h3", {text: name}),
      lineChart(records.filter((r) => r.env_step !== null).map((r) => [r.env_step, r.score]), `${name} score over env steps`),
      table(["iteration", "checkpoint", "env step", "score", "geometric mean", "episodes", "skills"],
        records.map((r) => el("tr", {}, el("td", {class: "num", text: r.iteration ?? "after the run"}),
          el("td", {class: "num", text: r.checkpoint_step}), el("td", {class: "num", text: r.env_step ?? "-"}),
          el("td", {class: "num", text: fmt(r.score)}), el("td", {class: "num", text: fmt(r.score_unfloored)}),
          el("td", {class: "num", text: r.episodes}), el("td", {class: "num", text: r.skills ?? "-"}))))]));
  };
  await draw(true);
  live(() => draw(false));
}

window.addEventListener("hashchange", route);
route();
