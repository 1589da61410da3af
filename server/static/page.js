// The script of the server's page (GET /, server/routes/page.py). No framework, no external
// network: the live panel polls GET /stats; the try-it form reads GET /info and asks POST /act
// once per strategy valid for the bundle, with return_members, and shows the server's own error
// message when a request is refused. An API key, when the server needs one, is kept in memory
// and sent as the X-API-Key header. The page's state is on window.seerlPage (the tests read it).
"use strict";
(function () {
  const config = JSON.parse(document.getElementById("page-config").textContent);
  const $ = (id) => document.getElementById(id);
  const page = {
    apiKey: "",
    info: null,
    imageLike: false, // large or multi-axis observations: random ones only
    observation: null, // the observation of the last request (parsed), or undefined if not JSON
    body: null, // the last request body sent for the first strategy
    results: null, // [{strategy, response}] of the last successful try
    error: null, // {status, detail, strategy} of the last refused try
    stats: null, // the last GET /stats answer
    statsUpdates: 0,
    tries: 0, // finished tries of the form (answered or refused)
  };
  window.seerlPage = page;

  function headers(extra) {
    const out = Object.assign({}, extra || {});
    if (page.apiKey) out["X-API-Key"] = page.apiKey;
    return out;
  }

  // One request: {ok, status, data (parsed JSON or null), text, detail (the server's message)}.
  async function call(method, url, body) {
    let response;
    try {
      response = await fetch(url, {
        method: method,
        headers: headers(body === undefined ? {} : { "Content-Type": "application/json" }),
        body: body,
        cache: "no-store",
      });
    } catch (err) {
      return { ok: false, status: 0, data: null, text: "", detail: "request failed: " + err };
    }
    const text = await response.text();
    let data = null;
    try {
      data = JSON.parse(text);
    } catch (_) {
      data = null;
    }
    const detail =
      data && typeof data.detail === "string"
        ? data.detail
        : text.slice(0, 500) || response.statusText || "no answer body";
    return { ok: response.ok, status: response.status, data: data, text: text, detail: detail };
  }

  // ------------------------------------------------------------------ observations

  function bound(v, fallback) {
    if (v === undefined || v === null) return fallback;
    if (v === "inf" || v === "Infinity") return Infinity;
    if (v === "-inf" || v === "-Infinity") return -Infinity;
    return Number(v);
  }

  function boundsOf(space, key, size, fallback) {
    const b = space[key];
    if (Array.isArray(b)) return b.map((v) => bound(v, fallback));
    return new Array(size).fill(bound(b, fallback)); // /info writes one number for equal bounds
  }

  function sizeOf(space) {
    return (space.shape || []).reduce((a, b) => a * b, 1);
  }

  function gaussian() {
    const u = 1 - Math.random();
    return Math.sqrt(-2 * Math.log(u)) * Math.cos(2 * Math.PI * Math.random());
  }

  function reshape(flat, shape) {
    if (shape.length === 0) return flat[0];
    if (shape.length === 1) return flat;
    const step = flat.length / shape[0];
    const out = [];
    for (let i = 0; i < shape[0]; i++) out.push(reshape(flat.slice(i * step, (i + 1) * step), shape.slice(1)));
    return out;
  }

  // A random observation inside the space's bounds (a standard normal where a side is unbounded).
  function randomObservation(space) {
    if (space.type === "discrete") return Math.floor(Math.random() * space.n);
    const size = sizeOf(space);
    const low = boundsOf(space, "low", size, -Infinity);
    const high = boundsOf(space, "high", size, Infinity);
    const integer = /int/.test(space.dtype || "");
    const flat = new Array(size);
    for (let i = 0; i < size; i++) {
      const lo = low[i];
      const hi = high[i];
      let v;
      if (isFinite(lo) && isFinite(hi)) v = lo + Math.random() * (hi - lo);
      else if (isFinite(lo)) v = lo + Math.abs(gaussian());
      else if (isFinite(hi)) v = hi - Math.abs(gaussian());
      else v = gaussian();
      v = integer ? Math.round(v) : Math.round(v * 1e4) / 1e4;
      flat[i] = Math.min(Math.max(v, lo), hi);
    }
    return reshape(flat, space.shape || []);
  }

  function describeSpace(space) {
    if (space.type === "discrete") return "an integer in [0, " + (space.n - 1) + "]";
    const shape = (space.shape || []).join("×") || "scalar";
    return "shape " + shape + ", " + (space.dtype || "float32");
  }

  // ------------------------------------------------------------------ formatting

  function formatValue(v) {
    if (Array.isArray(v)) return "[" + v.map(formatValue).join(", ") + "]";
    if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(4);
    return String(v);
  }

  function cell(row, text, value) {
    const td = document.createElement("td");
    td.textContent = text;
    if (value !== undefined) {
      td.className = "action";
      td.dataset.value = JSON.stringify(value);
    }
    row.appendChild(td);
    return td;
  }

  function table(id, head) {
    const t = document.createElement("table");
    t.id = id;
    const tr = t.createTHead().insertRow();
    for (const h of head) {
      const th = document.createElement("th");
      th.textContent = h;
      tr.appendChild(th);
    }
    t.createTBody();
    return t;
  }

  // ------------------------------------------------------------------ the form

  async function loadInfo() {
    const help = $("obs-help");
    const r = await call("GET", "info");
    if (!r.ok) {
      help.textContent = "GET /info → HTTP " + r.status + ": " + r.detail;
      help.className = "error";
      return;
    }
    page.info = r.data;
    const space = r.data.observation_space;
    page.imageLike = space.type === "box" && ((space.shape || []).length >= 2 || sizeOf(space) > 64);
    const names = r.data.strategies.map((s) => s.name).join(", ");
    help.className = "note";
    help.textContent =
      "observation: " + describeSpace(space) + (page.imageLike ? " (random observations only)" : "") +
      " · strategies for this " + r.data.action_space.type + " action space: " + names;
    const area = $("observation");
    if (page.imageLike) {
      area.disabled = true;
      area.value = "";
      area.placeholder =
        "a random observation of " + describeSpace(space) + " is drawn on Random (and on the first Act)";
    } else {
      area.placeholder = "observation as JSON, " + describeSpace(space) + ", e.g. " +
        JSON.stringify(randomObservation(space));
    }
    $("act-submit").disabled = false;
  }

  function randomise() {
    if (!page.info) return;
    const obs = randomObservation(page.info.observation_space);
    if (page.imageLike) {
      page.observation = obs;
      page.drawn = (page.drawn || 0) + 1;
      $("observation").placeholder =
        "random observation no. " + page.drawn + " of " + describeSpace(page.info.observation_space) +
        " drawn; Act sends it, Random draws another";
    } else {
      $("observation").value = JSON.stringify(obs);
    }
  }

  function seedJson() {
    const seed = $("seed").value.trim();
    if (seed === "") return null;
    return /^-?\d+$/.test(seed) ? seed : JSON.stringify(seed); // the server says what it expects
  }

  function showError(message) {
    const box = $("act-error");
    box.textContent = message;
    box.hidden = false;
  }

  async function act(event) {
    event.preventDefault();
    if (!page.info) return;
    const result = $("act-result");
    $("act-error").hidden = true;
    result.dataset.state = "pending";
    result.textContent = "asking every strategy…";
    let text;
    if (page.imageLike) {
      if (page.observation === null || page.observation === undefined) randomise();
      text = JSON.stringify(page.observation);
    } else {
      text = $("observation").value.trim();
      try {
        page.observation = JSON.parse(text);
      } catch (_) {
        page.observation = undefined; // sent as typed: the server's message says what is wrong
      }
    }
    const extra = ['"return_members": true', '"deterministic": ' + $("deterministic").checked];
    const seed = seedJson();
    if (seed !== null) extra.push('"seed": ' + seed);
    const results = [];
    page.error = null;
    for (const strategy of page.info.strategies.map((s) => s.name)) {
      const body =
        '{"observation": ' + text + ', "strategy": ' + JSON.stringify(strategy) + ", " + extra.join(", ") + "}";
      if (!results.length) page.body = body;
      const r = await call("POST", "act", body);
      if (!r.ok) {
        page.error = { status: r.status, detail: r.detail, strategy: strategy };
        page.results = null;
        result.dataset.state = "error";
        result.textContent = "";
        showError("POST /act (strategy " + strategy + ") → HTTP " + r.status + ": " + r.detail);
        page.tries += 1;
        pollStats();
        return;
      }
      results.push({ strategy: strategy, response: r.data });
    }
    page.results = results;
    renderResults(results);
    result.dataset.state = "ok";
    page.tries += 1;
    pollStats();
  }

  function renderResults(results) {
    const result = $("act-result");
    result.textContent = "";
    const first = results[0].response;
    const same = results.every(
      (r) => JSON.stringify(r.response.member_actions) === JSON.stringify(first.member_actions)
    );
    const columns = same ? [{ label: "action", index: 0 }] : results.map((r, i) => ({ label: r.strategy, index: i }));
    const byIndex = {};
    for (const m of page.info.members) byIndex[m.index] = m;
    const members = table("member-actions", ["member", "cycle", "weight w"].concat(columns.map((c) => c.label)));
    first.members.forEach((index, k) => {
      const row = members.tBodies[0].insertRow();
      row.dataset.member = String(index);
      const info = byIndex[index] || {};
      cell(row, "#" + index);
      cell(row, info.cycle === undefined || info.cycle === null ? "—" : String(info.cycle));
      cell(row, info.weight === undefined ? "—" : formatValue(info.weight));
      for (const c of columns) {
        const v = results[c.index].response.member_actions[k];
        cell(row, formatValue(v), v);
      }
    });
    const answers = table("strategy-answers", ["strategy", "action", "agreement", "members"]);
    for (const r of results) {
      const row = answers.tBodies[0].insertRow();
      row.dataset.strategy = r.strategy;
      cell(row, r.strategy);
      cell(row, formatValue(r.response.action), r.response.action);
      const agreement = cell(row, r.response.agreement.toFixed(3));
      agreement.dataset.value = JSON.stringify(r.response.agreement);
      const bar = document.createElement("span");
      bar.className = "bar";
      bar.style.width = Math.round(60 * r.response.agreement) + "px";
      agreement.appendChild(bar);
      cell(row, r.response.members.map((i) => "#" + i).join(" "));
    }
    const h = document.createElement("h3");
    h.textContent = "each member's action" + (same ? "" : " (per strategy: sampled)");
    const h2 = document.createElement("h3");
    h2.textContent = "each strategy's answer (bundle " + first.bundle + ")";
    result.append(h, members, h2, answers);
  }

  // ------------------------------------------------------------------ the live panel

  async function pollStats() {
    const r = await call("GET", "stats");
    const status = $("live-status");
    const live = $("live");
    if (!r.ok) {
      status.textContent = "GET /stats → HTTP " + r.status + ": " + r.detail;
      status.className = "error";
      live.dataset.state = "error";
      return;
    }
    const s = r.data;
    page.stats = s;
    page.statsUpdates += 1;
    const body = $("live-table").tBodies[0];
    body.textContent = "";
    const ms = (v) => (v === null || v === undefined ? "—" : v.toFixed(3));
    for (const row of s.strategies) {
      const tr = body.insertRow();
      tr.dataset.strategy = row.strategy;
      cell(tr, row.strategy);
      cell(tr, String(row.requests));
      cell(tr, String(row.errors));
      cell(tr, row.rate_per_s.toFixed(2));
      cell(tr, ms(row.p50_ms)).title = "over the " + row.latency_over;
      cell(tr, ms(row.p99_ms)).title = "over the " + row.latency_over;
    }
    if (!s.strategies.length) {
      const tr = body.insertRow();
      const td = cell(tr, "no /act requests yet");
      td.colSpan = 6;
    }
    const errors = $("live-errors");
    errors.textContent = "";
    for (const e of s.error_counts) {
      const li = document.createElement("li");
      li.textContent = e.route + " → " + e.status + ": " + e.count;
      errors.appendChild(li);
    }
    renderAuto(s.auto);
    status.className = "note";
    status.textContent =
      s.requests + " answered, " + s.errors + " refused · " + s.rate_per_s.toFixed(2) +
      " req/s over the last " + s.window_s.toFixed(1) + " s · " + s.in_flight + " in flight · updated " +
      new Date().toLocaleTimeString();
    live.dataset.state = "filled";
  }

  function renderAuto(auto) {
    const panel = $("auto-panel");
    panel.hidden = !auto;
    if (!auto) return;
    const body = $("auto-table").tBodies[0];
    body.textContent = "";
    const num = (v) => (v === null || v === undefined ? "—" : v.toFixed(1));
    for (const arm of auto.arms) {
      const tr = body.insertRow();
      tr.dataset.candidate = arm.name;
      const marks = [arm.baseline ? "decision's winner" : "", arm.leader ? "leader" : ""]
        .filter(Boolean).join(", ");
      cell(tr, arm.name + (marks ? " (" + marks + ")" : ""));
      cell(tr, String(arm.episodes));
      cell(tr, String(arm.in_flight));
      cell(tr, num(arm.mean));
      cell(tr, "[" + num(arm.ci95[0]) + ", " + num(arm.ci95[1]) + "]");
      cell(tr, num(arm.cvar10));
      cell(tr, (100 * arm.share).toFixed(1) + " %");
    }
    $("auto-status").textContent =
      auto.episodes + " episodes reported, " + auto.in_flight + " in flight · ranked by " +
      auto.rank_by + " · alpha " + auto.alpha + " · floor " +
      (auto.floor === null ? "none (0)" : num(auto.floor)) + " · conservative margin " +
      num(auto.margin) + " (>= 0: the budget held so far)";
  }

  // ------------------------------------------------------------------ start

  $("act-form").addEventListener("submit", act);
  $("randomise").addEventListener("click", randomise);
  if (config.api_key_required) {
    const auth = $("auth");
    auth.hidden = false;
    $("obs-help").textContent = "this server needs an API key: enter it above";
    auth.addEventListener("submit", async (event) => {
      event.preventDefault();
      page.apiKey = $("api-key").value;
      const fragment = await call("GET", "page/bundle");
      const note = $("auth-status");
      if (!fragment.ok) {
        note.className = "error";
        note.textContent = "HTTP " + fragment.status + ": " + fragment.detail;
        return;
      }
      note.className = "note";
      note.textContent = "key accepted";
      $("bundle").innerHTML = fragment.text; // the server's own fragment (escaped there)
      await loadInfo();
    });
  } else {
    loadInfo();
  }
  pollStats();
  setInterval(pollStats, config.refresh_ms);
})();
