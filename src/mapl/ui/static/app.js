// mapl ui: every text from the store (prompts, replies, names) goes into the DOM with textContent, never as markup.
"use strict";

const state = { summary: null, pairs: [], shown: [], current: null, pair: null, step: 0 };
const ANSWER_KEYS = { "1": 0, "2": 1, "e": 2, "=": 2, "s": "skip" };
const Y_TEXT = { 0: "first", 1: "second", 0.5: "equal" };

function $(id) { return document.getElementById(id); }

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
  for (const c of children) node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return node;
}

function svgEl(tag, attrs) {
  const node = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
  return node;
}

async function getJSON(url) {
  const r = await fetch(url, { headers: { "Accept": "application/json" } });
  if (!r.ok) throw new Error(url + ": " + r.status);
  return r.json();
}

function fill(select, values) {
  for (const v of values) select.append(el("option", { value: v }, v));
}

// --- the list ---------------------------------------------------------------------------------------------

function matches(p) {
  const objective = $("f-objective").value, teacher = $("f-teacher").value, kind = $("f-agreement").value;
  const words = $("f-search").value.trim().toLowerCase(), round = $("f-round").value;
  if (round && String(p.round) !== round) return false;
  const labels = p.labels.filter(l => (!objective || l.objective === objective) && (!teacher || l.source === teacher));
  if ((objective || teacher) && !labels.length && kind !== "unlabelled") return false;
  if (kind === "split" && !labels.some(l => l.split)) return false;
  if (kind === "expert" && !labels.some(l => l.expert_agrees === false)) return false;
  if (kind === "unlabelled") {
    const mine = "human:" + state.summary.who;
    if (p.labels.some(l => l.source === mine && (!objective || l.objective === objective))) return false;
  }
  if (words) {
    const hay = [p.pair_id, p.traj_a, p.traj_b, "round " + p.round, ...p.labels.map(l => l.source)].join(" ");
    if (!hay.toLowerCase().includes(words)) return false;
  }
  return true;
}

function renderList() {
  state.shown = state.pairs.filter(matches);
  const list = $("pair-list");
  list.replaceChildren();
  for (const p of state.shown) {
    const li = el("li", { "data-pair": p.pair_id }, `pair ${p.pair_id}: ${p.traj_a} vs ${p.traj_b}, round ${p.round}`);
    if (p.split) li.append(el("span", { class: "flag" }, "split"));
    if (p.against_expert) li.append(el("span", { class: "flag" }, "vs expert"));
    if (p.pair_id === state.current) li.classList.add("current");
    li.addEventListener("click", () => enqueue(() => openPair(p.pair_id)));
    list.append(li);
  }
  $("list-count").textContent = `${state.shown.length} of ${state.pairs.length} pairs`;
}

async function loadPairs() {
  state.pairs = await getJSON("/api/pairs");
  renderList();
}

// --- one pair ---------------------------------------------------------------------------------------------

const PLOTS = [
  ["forward velocity vx (dashed: command), m/s", d => d.commands.map(c => c[0]), d => d.lin_vel_xy.map(v => v[0])],
  ["lateral velocity vy (dashed: command), m/s", d => d.commands.map(c => c[1]), d => d.lin_vel_xy.map(v => v[1])],
  ["yaw rate (dashed: command), rad/s", d => d.commands.map(c => c[2]), d => d.yaw_rate.map(v => v[0])],
  ["base height, m", null, d => d.base_height.map(v => v[0])],
  ["roll, rad", null, d => d.roll_pitch.map(v => v[0])],
  ["pitch, rad", null, d => d.roll_pitch.map(v => v[1])],
];

function plot(title, series) {
  const w = 240, h = 110, pad = 26;
  const all = series.flatMap(s => s.values).filter(Number.isFinite);
  if (!all.length) return el("figure", {}, el("figcaption", {}, title + ": no finite values"));
  let lo = Math.min(...all), hi = Math.max(...all);
  if (hi - lo < 1e-6) { lo -= 0.05; hi += 0.05; }
  const svg = svgEl("svg", { width: w, height: h, viewBox: `0 0 ${w} ${h}`, role: "img" });
  svg.append(svgEl("line", { class: "axis", x1: pad, y1: h - pad / 2, x2: w - 4, y2: h - pad / 2 }));
  for (const [y, v] of [[8, hi], [h - pad / 2, lo]]) {
    const t = svgEl("text", { x: 2, y: y + 3 });
    t.textContent = v.toFixed(2);
    svg.append(t);
  }
  for (const s of series) {
    const n = s.values.length;
    const pts = s.values.flatMap((v, i) => Number.isFinite(v) ?
      [`${pad + (i * (w - pad - 6)) / Math.max(1, n - 1)},${8 + ((hi - v) * (h - pad / 2 - 8)) / (hi - lo)}`] : []);
    svg.append(svgEl("polyline", { class: s.cls, points: pts.join(" ") }));
  }
  return el("figure", {}, svg, el("figcaption", {}, title));
}

function renderPlots(features) {
  const box = $("plots");
  box.replaceChildren();
  for (const [title, command, measured] of PLOTS) {
    const series = [];
    for (const side of ["a", "b"]) {
      const d = features[side];
      if (!d || !d.commands || !d.lin_vel_xy) continue;
      if (command) series.push({ cls: side + " cmd", values: command(d) });
      series.push({ cls: side, values: measured(d) });
    }
    if (series.length) box.append(plot(title, series));
  }
  box.append(el("p", { class: "muted" }, "blue: trajectory 0 (first), orange: trajectory 1 (second); one point per state"));
}

// Clips are rendered by the server on first request (a few seconds on a CPU); a failure shows its reason.
function renderClips(pair) {
  const box = $("clips");
  box.replaceChildren();
  for (const [side, name] of [["a", "first"], ["b", "second"]]) {
    const traj = pair["traj_" + side];
    const caption = el("figcaption", {}, `${name}: trajectory ${traj}`);
    const fig = el("figure", { class: side });
    if (!pair.clips[side]) {
      fig.append(el("p", { class: "muted" }, "no clip: stored without joint states"), caption);
      box.append(fig);
      continue;
    }
    const video = el("video", { "data-traj": traj, autoplay: "", loop: "", playsinline: "", controls: "" });
    video.muted = true;  // the property, not the attribute, is what lets autoplay start
    video.addEventListener("error", async () => {
      const r = await fetch("/api/clip?traj=" + traj).catch(() => null);
      const got = r ? await r.json().catch(() => ({})) : {};
      video.replaceWith(el("p", { class: "muted clip-error" }, got.error || "the clip could not be played"));
    }, { once: true });
    video.src = "/api/clip?traj=" + encodeURIComponent(traj);
    fig.append(video, caption);
    box.append(fig);
  }
}

function renderLabels(labels) {
  const body = $("labels").querySelector("tbody");
  body.replaceChildren();
  for (const l of labels) {
    const expert = l.expert === null ? "" : `${Y_TEXT[l.expert]} (${l.expert_agrees ? "agrees" : "disagrees"})`;
    body.append(el("tr", {}, el("td", {}, l.objective), el("td", {}, l.source), el("td", {}, l.query),
      el("td", {}, Y_TEXT[l.label] ?? l.label), el("td", {}, l.votes.join(" / ")), el("td", {}, expert)));
  }
}

function renderPrompts(prompts) {
  const box = $("prompts");
  box.replaceChildren();
  if (!prompts.length) box.append(el("p", { class: "muted" }, "no teacher prompt for this pair"));
  for (const p of prompts) {
    const part = el("div", { class: "prompt" });
    part.append(el("h4", {}, `${p.query} ${p.objectives.join(", ")}: prompt ${p.prompt_hash}`));
    if (p.computed) {
      part.append(el("p", { class: "muted" }, "answers computed by the rule teacher: no prompt or reply text"));
    } else {
      part.append(el("p", {}, `this pair is "pair": ${p.position} of the ${p.batch_pairs} pairs in the request`));
      if (p.messages) {
        for (const m of p.messages) {
          part.append(el("details", {}, el("summary", {}, `${m.role} message (${m.content.length} characters)`),
            el("pre", { class: "message" }, m.content)));
        }
      } else {
        part.append(el("p", { class: "muted" }, "the prompt could not be rebuilt from the store (other objective files?)"));
      }
      for (const r of p.replies) {
        const answers = Object.entries(r.answers).map(([k, v]) => `${k}: ${v < 0 ? "none" : v}`).join(", ");
        part.append(el("div", { class: "reply" },
          el("p", {}, `sample ${r.sample} from ${r.model}; answer for this pair: ${answers}` +
            (r.issues.length ? `; issues: ${r.issues.join(", ")}` : "")),
          el("p", { class: "muted" }, `${r.prompt_tokens} prompt + ${r.completion_tokens} completion tokens, ` +
            `$${r.cost_usd.toFixed(6)} at list price; finish: ${r.finish_reason ?? "?"}`),
          el("pre", { class: "reply-text" }, r.text)));
      }
    }
    box.append(part);
  }
}

function renderSteps() {
  const box = $("objective-steps");
  box.replaceChildren(el("b", {}, "label: "));
  const mine = "human:" + state.summary.who;
  state.pair.objectives.forEach((o, i) => {
    const done = state.pair.labels.find(l => l.source === mine && l.objective === o);
    const span = el("span", { "data-objective": o }, done ? `${o} (${Y_TEXT[done.label]})` : o);
    if (i === state.step) span.classList.add("current");
    if (done) span.classList.add("done");
    box.append(span);
  });
}

async function openPair(id) {
  state.current = id;
  state.pair = await getJSON("/api/pair?id=" + encodeURIComponent(id));
  const mine = "human:" + state.summary.who;
  const open = state.pair.objectives.findIndex(o => !state.pair.labels.some(l => l.source === mine && l.objective === o));
  state.step = Math.max(0, open);  // the first objective I have not answered
  $("pair-empty").hidden = true;
  $("pair").hidden = false;
  $("pair-title").textContent = `Pair ${id}: trajectory ${state.pair.traj_a} (first) vs ${state.pair.traj_b} (second)`;
  $("label-status").textContent = "";
  renderSteps();
  renderClips(state.pair);
  renderPlots(state.pair.features);
  renderLabels(state.pair.labels);
  renderPrompts(state.pair.prompts);
  for (const li of $("pair-list").children) li.classList.toggle("current", li.dataset.pair === String(id));
  prefetchNext(id);
}

// The next pair's clips are asked for while this one is looked at, so labelling never waits for a render.
function prefetchNext(id) {
  const i = state.shown.findIndex(p => p.pair_id === id);
  const next = state.shown[i + 1];
  if (!next) return;
  for (const traj of [next.traj_a, next.traj_b]) fetch("/api/clip?traj=" + traj).catch(() => null);
}

function move(delta) {
  if (!state.shown.length) return Promise.resolve();
  const i = state.shown.findIndex(p => p.pair_id === state.current);
  const next = state.shown[Math.min(state.shown.length - 1, Math.max(0, i < 0 ? 0 : i + delta))];
  return next ? openPair(next.pair_id) : Promise.resolve();
}

// Keys pressed while a label is being stored wait their turn, so each answer goes to the objective shown next.
let pending = Promise.resolve();
function enqueue(job) {
  pending = pending.then(job).catch(err => { $("label-status").textContent = "error: " + err.message; });
}

async function answer(value) {
  if (!state.pair) return;
  const objective = state.pair.objectives[state.step];
  if (value !== "skip") {
    const r = await fetch("/api/label", {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ pair_id: state.pair.pair_id, objective, answer: value }),
    });
    const got = await r.json();
    if (!r.ok || !got.written) {
      $("label-status").textContent = "not stored: " + (got.error || "a label of another teacher has this key");
      return;
    }
    state.pair = await getJSON("/api/pair?id=" + state.pair.pair_id);
    $("label-status").textContent = `stored ${objective}: ${["first", "second", "equal"][value]}`;
  }
  state.step += 1;
  if (state.step >= state.pair.objectives.length) {
    await loadPairs();
    return move(1);
  }
  renderSteps();
  renderLabels(state.pair.labels);
}

// --- agreement --------------------------------------------------------------------------------------------

function pct(cell) { return cell.accuracy === null ? "-" : `${(100 * cell.accuracy).toFixed(0)}% (${cell.agree}/${cell.common ?? cell.labeled})`; }

async function renderAgreement() {
  const data = await getJSON("/api/agreement");
  const box = $("agreement");
  box.replaceChildren();
  for (const [objective, info] of Object.entries(data.objectives)) {
    box.append(el("h3", {}, objective));
    const t = el("table", {}, el("tr", {}, el("th", {}, "teacher"), el("th", {}, "teacher"), el("th", {}, "agreement (same label)")));
    for (const p of info.pairs) t.append(el("tr", {}, el("td", {}, p.a), el("td", {}, p.b), el("td", {}, pct(p))));
    if (!info.pairs.length) t.append(el("tr", {}, el("td", { colspan: 3 }, "one teacher only")));
    box.append(t);
    if (info.expert.length) {
      const e = el("table", {}, el("tr", {}, el("th", {}, "teacher"), el("th", {}, "vs expert, all its pairs"),
        el("th", {}, "vs expert, pairs a person labelled")));
      for (const r of info.expert) e.append(el("tr", {}, el("td", {}, r.source), el("td", {}, pct(r.all)), el("td", {}, pct(r.human_pairs))));
      box.append(e);
    }
  }
  if (!data.has_expert) box.append(el("p", { class: "muted" }, "no expert split here (only mapl accuracy folders have one: rollout.npz)"));
}

function showTab(name) {
  $("pairs-view").hidden = name !== "pairs";
  $("agreement-view").hidden = name !== "agreement";
  $("tab-pairs").classList.toggle("active", name === "pairs");
  $("tab-agreement").classList.toggle("active", name === "agreement");
  if (name === "agreement") renderAgreement();
}

// --- start ------------------------------------------------------------------------------------------------

async function start() {
  state.summary = await getJSON("/api/summary");
  $("store").textContent = `${state.summary.store} (labelling as human:${state.summary.who})`;
  fill($("f-round"), state.summary.rounds);
  fill($("f-objective"), state.summary.objectives);
  fill($("f-teacher"), state.summary.teachers);
  for (const id of ["f-round", "f-objective", "f-teacher", "f-agreement"]) $(id).addEventListener("change", renderList);
  $("f-search").addEventListener("input", renderList);
  $("tab-pairs").addEventListener("click", () => showTab("pairs"));
  $("tab-agreement").addEventListener("click", () => showTab("agreement"));
  for (const b of document.querySelectorAll(".answers button")) {
    b.addEventListener("click", () => enqueue(() => answer(b.dataset.answer === "skip" ? "skip" : Number(b.dataset.answer))));
  }
  document.addEventListener("keydown", ev => {
    if (ev.target instanceof HTMLInputElement || ev.target instanceof HTMLSelectElement || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    if (ev.key in ANSWER_KEYS) { ev.preventDefault(); enqueue(() => answer(ANSWER_KEYS[ev.key])); }
    else if (ev.key === "j" || ev.key === "ArrowDown") { ev.preventDefault(); enqueue(() => move(1)); }
    else if (ev.key === "k" || ev.key === "ArrowUp") { ev.preventDefault(); enqueue(() => move(-1)); }
  });
  await loadPairs();
  document.body.dataset.ready = "1";
}

start();
