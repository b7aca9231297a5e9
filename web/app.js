// brittlestar live page. Plain ES2020, no build step, no external resources.
//
// Data flow: GET /events (server-sent events, each event one /status JSON) with a
// fallback to polling GET /status; GET /frame.jpg refreshed at a chosen rate; the
// buttons and the floor view call the daemon's JSON API, with the bearer token from
// the header field (kept in localStorage) on every request.
//
// World frame: x right, y up, metres; angles in degrees in the API.
'use strict';

(function () {
  const $ = (id) => document.getElementById(id);

  // ---- constants ------------------------------------------------------------------
  const LIMBS = 5;
  const SPRINGS = 4;
  // Default limb directions relative to the heading theta (the paper's leading-limb
  // angles phi_i, primitive i leads with limb i). Overridden by status.robot.limb_angles_deg.
  const DEFAULT_LIMB_PHI_DEG = [90, 18, 306, 234, 162];
  const DEFAULT_TANK = { min_m: [-0.5, -0.3], max_m: [0.5, 0.3] };
  const LIMB_LEN_M = 0.10;
  const BODY_R_M = 0.03;
  const PATH_MAX = 5000;
  const POLL_MS = 500;
  const SSE_RETRY_MS = 15000;
  const TOKEN_KEY = 'brittlestar.token';

  // ---- state ----------------------------------------------------------------------
  const app = {
    status: null,
    statusCount: 0,
    transport: 'off',
    framesLoaded: 0,
    frameSize: null,
    path: [],        // robot_in_world positions [{x, y, t}]
    goalPath: [],    // goal positions over time (floating goal)
    tank: DEFAULT_TANK,
    view: null,      // world <-> canvas transform
    hover: null,
  };
  window.brittlestar = app; // for the browser test and for poking from the console

  // ---- helpers --------------------------------------------------------------------
  const isNum = (v) => typeof v === 'number' && Number.isFinite(v);
  const fmt = (v, d = 3) => (isNum(v) ? v.toFixed(d) : '—');
  const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));

  function fmtValue(v) {
    if (v === null || v === undefined) return '—';
    if (typeof v === 'number') return Number.isInteger(v) ? String(v) : v.toFixed(3);
    if (typeof v === 'boolean') return v ? 'yes' : 'no';
    if (Array.isArray(v)) return v.length > 9 ? `[${v.length} values]` : `[${v.map(fmtValue).join(', ')}]`;
    if (typeof v === 'object') return fmtObject(v);
    return String(v);
  }

  // A compact one-line rendering of a small JSON object: "k=v · k=v".
  function fmtObject(o, skip = []) {
    if (o === null || o === undefined) return '—';
    if (typeof o !== 'object') return fmtValue(o);
    const parts = [];
    for (const [k, v] of Object.entries(o)) {
      if (skip.includes(k)) continue;
      if (v !== null && typeof v === 'object' && !Array.isArray(v)) {
        parts.push(`${k}{${fmtObject(v)}}`);
      } else {
        parts.push(`${k}=${fmtValue(v)}`);
      }
    }
    return parts.length ? parts.join(' · ') : '—';
  }

  function log(msg, isErr = false) {
    const li = document.createElement('li');
    const t = new Date();
    li.innerHTML = `<time>${t.toTimeString().slice(0, 8)}</time>${esc(msg)}`;
    if (isErr) li.className = 'err';
    const ol = $('log');
    ol.prepend(li);
    while (ol.children.length > 100) ol.lastChild.remove();
  }

  function token() {
    return (localStorage.getItem(TOKEN_KEY) || '').trim();
  }

  function headers(extra = {}) {
    const h = Object.assign({ accept: 'application/json' }, extra);
    const t = token();
    if (t) h.authorization = `Bearer ${t}`;
    return h;
  }

  // One JSON API call; resolves to the parsed body, or throws an Error whose message is
  // the daemon's own error message when it sent one.
  async function api(method, path, body) {
    const init = { method, headers: headers(body !== undefined ? { 'content-type': 'application/json' } : {}), cache: 'no-store' };
    if (body !== undefined) init.body = JSON.stringify(body);
    const res = await fetch(path, init);
    const text = await res.text();
    let data = null;
    if (text) {
      try { data = JSON.parse(text); } catch (_) { data = text; }
    }
    if (!res.ok) {
      let msg = (data && (data.message || data.error)) || (typeof data === 'string' ? data : '') || res.statusText;
      if (res.status === 401 || res.status === 403) {
        msg = `${msg} (enter the daemon's API token in the header field)`;
        $('token').focus();
      }
      const err = new Error(`${method} ${path}: ${res.status} ${msg}`);
      err.status = res.status;
      throw err;
    }
    return data;
  }

  async function action(label, method, path, body) {
    try {
      const data = await api(method, path, body);
      log(`${label}: ok${data && typeof data === 'object' && data.message ? ' · ' + data.message : ''}`);
      return data;
    } catch (e) {
      log(e.message, true);
      return undefined;
    }
  }

  // ---- status ---------------------------------------------------------------------
  function tankFrom(s) {
    const t = s && s.tank;
    if (t && Array.isArray(t.min_m) && Array.isArray(t.max_m) && t.min_m.every(isNum) && t.max_m.every(isNum)) {
      return { min_m: t.min_m, max_m: t.max_m };
    }
    if (t && [t.x_min_m, t.y_min_m, t.x_max_m, t.y_max_m].every(isNum)) {
      return { min_m: [t.x_min_m, t.y_min_m], max_m: [t.x_max_m, t.y_max_m] };
    }
    return null;
  }

  function goalPoint(s) {
    const g = s && s.goal;
    if (g && isNum(g.x_m) && isNum(g.y_m)) return { x: g.x_m, y: g.y_m };
    // Following the goal marker: the daemon may report where the marker is.
    const m = s && (s.goal_marker || (g && g.marker));
    if (m && isNum(m.x_m) && isNum(m.y_m)) return { x: m.x_m, y: m.y_m };
    return null;
  }

  function maskBits(v) {
    if (isNum(v)) return v >>> 0;
    if (typeof v === 'string') {
      const n = v.startsWith('0b') ? parseInt(v.slice(2), 2) : Number(v);
      return Number.isFinite(n) ? n >>> 0 : 0;
    }
    if (Array.isArray(v)) return v.reduce((acc, on, i) => (on ? acc | (1 << i) : acc), 0) >>> 0;
    if (v && typeof v === 'object' && isNum(v.bits)) return v.bits >>> 0;
    return 0;
  }

  // Tripped SMAs as a bit set, from safety.trips when it names SMAs (a mask, a list of
  // indices, or a list of {sma}/{index} objects). A plain counter names none.
  function tripBits(trips) {
    if (Array.isArray(trips)) {
      let bits = 0;
      for (const t of trips) {
        const i = isNum(t) ? t : t && (isNum(t.sma) ? t.sma : t.index);
        if (isNum(i) && i >= 0 && i < LIMBS * SPRINGS) bits |= 1 << i;
      }
      return bits >>> 0;
    }
    if (trips && typeof trips === 'object' && 'mask' in trips) return maskBits(trips.mask);
    return 0;
  }

  function handleStatus(s) {
    if (!s || typeof s !== 'object') return;
    const prev = app.status;
    app.status = s;
    app.statusCount += 1;
    const tank = tankFrom(s);
    if (tank) app.tank = tank;

    // state badge
    const state = typeof s.state === 'string' ? s.state : 'unknown';
    const badge = $('state');
    badge.textContent = state;
    badge.className = `badge state-${/^[a-z]+$/.test(state) ? state : 'unknown'}`;
    if (prev && prev.state !== s.state) log(`state: ${prev.state} → ${s.state}`);

    // pose and path
    const p = s.pose;
    if (p && isNum(p.x_m) && isNum(p.y_m)) {
      const q = isNum(p.quality) ? ` · q ${p.quality.toFixed(2)}` : '';
      const age = isNum(p.age_ms) ? ` · ${Math.round(p.age_ms)} ms old` : '';
      $('pose').innerHTML = `x ${fmt(p.x_m)} m, y ${fmt(p.y_m)} m, θ ${fmt(p.theta_deg, 1)}°<span class="${isNum(p.age_ms) && p.age_ms > 1000 ? 'bad' : 'muted'}">${age}${q}</span>`;
      const last = app.path[app.path.length - 1];
      if (!last || Math.hypot(last.x - p.x_m, last.y - p.y_m) > 0.002) {
        app.path.push({ x: p.x_m, y: p.y_m, t: Date.now() });
        if (app.path.length > PATH_MAX) app.path.shift();
      }
    } else {
      $('pose').innerHTML = '<span class="warn">no pose (markers not seen)</span>';
    }

    // goal
    const g = s.goal;
    const gp = goalPoint(s);
    if (!g) {
      $('goal').textContent = 'none';
    } else if (g.follow) {
      $('goal').textContent = `follow ${g.follow}${gp ? ` (at ${fmt(gp.x)}, ${fmt(gp.y)})` : ''}`;
    } else {
      $('goal').textContent = `x ${fmt(g.x_m)} m, y ${fmt(g.y_m)} m`;
    }
    if (gp) {
      const last = app.goalPath[app.goalPath.length - 1];
      if (!last || Math.hypot(last.x - gp.x, last.y - gp.y) > 0.002) {
        app.goalPath.push({ x: gp.x, y: gp.y });
        if (app.goalPath.length > PATH_MAX) app.goalPath.shift();
      }
    }
    if (prev && JSON.stringify(prev.goal) !== JSON.stringify(s.goal)) {
      log(`goal: ${g ? (g.follow ? 'follow ' + g.follow : `(${fmt(g.x_m)}, ${fmt(g.y_m)}) m`) : 'cleared'}`);
      if (!g || !g.follow) app.goalPath = gp ? [gp] : [];
    }

    $('distance').textContent = isNum(s.distance_m) ? `${(s.distance_m * 100).toFixed(1)} cm` : '—';
    $('primitives-run').textContent = fmtValue(s.primitives_run);
    $('last-primitive').textContent = fmtPrimitive(s.last_primitive);

    renderHealth('link', s.link, ['connected', 'up', 'ok', 'alive']);
    renderHealth('camera', s.camera, ['ok', 'live', 'connected', 'up']);
    renderCalibration(s.calibration);
    renderSafety(s.safety);
    renderLamps(s.safety);
    renderGoals(s, prev);
    drawFloor();
    drawOverlay();
  }

  // Fields shown first for each section (the rest go to the tooltip).
  const SUMMARY_KEYS = {
    link: ['state', 'detail', 'rtt_ms', 'reconnects', 'frames_dropped', 'timeouts', 'connected', 'errors'],
    camera: ['state', 'fps', 'frame_age_ms', 'frames', 'source', 'ok'],
  };

  // "lead1 · 2.3 cm measured (5.0 cm predicted) · completed · 1.50 s"
  function fmtPrimitive(lp) {
    if (!lp || typeof lp !== 'object') return fmtValue(lp);
    const norm = (v) => (Array.isArray(v) && v.length >= 2 && v.every(isNum) ? Math.hypot(v[0], v[1]) : isNum(v) ? v : null);
    const parts = [lp.name !== undefined ? String(lp.name) : '?'];
    const m = norm(lp.measured_m);
    const p = norm(lp.predicted_m);
    if (m !== null || p !== null) {
      parts.push(`${m !== null ? (m * 100).toFixed(1) + ' cm measured' : 'not measured'}${p !== null ? ` (${(p * 100).toFixed(1)} cm predicted)` : ''}`);
    }
    if (lp.outcome) parts.push(String(lp.outcome));
    if (isNum(lp.duration_s)) parts.push(`${lp.duration_s.toFixed(2)} s`);
    return parts.join(' · ');
  }

  function renderHealth(id, o, okKeys) {
    const el = $(id);
    if (!o || typeof o !== 'object') { el.textContent = fmtValue(o); el.className = 'mono'; el.title = ''; return; }
    let healthy = null;
    for (const k of okKeys) if (typeof o[k] === 'boolean') { healthy = o[k]; break; }
    if (healthy === null && typeof o.state === 'string') healthy = /^(up|connected|ok|live|running|streaming)$/i.test(o.state);
    const keys = (SUMMARY_KEYS[id] || []).filter((k) => o[k] !== undefined && o[k] !== null);
    const shown = keys.length ? Object.fromEntries(keys.map((k) => [k, o[k]])) : o;
    el.textContent = fmtObject(shown);
    el.title = JSON.stringify(o, null, 1);
    el.className = `mono ${healthy === null ? '' : healthy ? 'ok' : 'bad'}`;
  }

  function renderCalibration(c) {
    const el = $('calibration');
    if (!c || typeof c !== 'object') { el.textContent = fmtValue(c); return; }
    const skip = ['image_from_world', 'world_from_image', 'homography'];
    const mKey = ['rms_error_m', 'error_m', 'rms_m', 'reprojection_error_m'].find((k) => isNum(c[k]));
    const pxKey = ['rms_error_px', 'error_px', 'reprojection_error_px'].find((k) => isNum(c[k]));
    let head = '';
    if (mKey) { head = `error ${(c[mKey] * 1000).toFixed(2)} mm · `; skip.push(mKey); }
    else if (pxKey) { head = `error ${c[pxKey].toFixed(2)} px · `; skip.push(pxKey); }
    const rest = fmtObject(c, skip);
    el.title = JSON.stringify(c, null, 1);
    el.className = `mono ${c.state === 'ok' ? 'ok' : typeof c.state === 'string' && c.state !== 'ok' ? 'warn' : ''}`;
    el.textContent = rest === '—' && head ? head.replace(/ · $/, '') : head + rest;
  }

  function renderSafety(sf) {
    const el = $('safety');
    if (!sf || typeof sf !== 'object') { el.textContent = fmtValue(sf); return; }
    const estop = sf.estop === true || (sf.estop && typeof sf.estop === 'object' && sf.estop.latched);
    el.innerHTML = `${estop ? '<span class="bad">E-STOP LATCHED</span> · ' : ''}${esc(fmtObject(sf, ['on_mask']))}`;
  }

  function buildLamps() {
    const tbody = $('lamps').querySelector('tbody');
    for (let limb = 0; limb < LIMBS; limb++) {
      const tr = document.createElement('tr');
      tr.innerHTML = `<th class="limb${limb === 0 ? ' lead' : ''}" scope="row">limb ${limb}</th>` +
        Array.from({ length: SPRINGS }, (_, s) => {
          const i = limb * SPRINGS + s;
          return `<td><span class="lamp" id="lamp-${i}" data-sma="${i}" title="SMA ${i}: limb ${limb}, spring ${s}"></span></td>`;
        }).join('');
      tbody.appendChild(tr);
    }
  }

  function renderLamps(sf) {
    const on = maskBits(sf && sf.on_mask);
    const tripped = tripBits(sf && sf.trips);
    for (let i = 0; i < LIMBS * SPRINGS; i++) {
      const el = $(`lamp-${i}`);
      const isOn = (on >>> i) & 1;
      const isTrip = (tripped >>> i) & 1;
      el.className = `lamp${isOn ? ' on' : ''}${isTrip ? ' tripped' : ''}`;
    }
    $('mask-hex').textContent = `on_mask 0x${on.toString(16).padStart(5, '0')}`;
  }

  // ---- transport: SSE with polling fallback ------------------------------------------
  let es = null;
  let pollTimer = null;

  function setConn(kind, text) {
    app.transport = kind;
    const el = $('conn');
    el.className = `conn conn-${kind}`;
    el.textContent = text;
  }

  function startSse() {
    if (!('EventSource' in window)) { startPolling(); return; }
    let opened = false;
    es = new EventSource('/events');
    es.onmessage = (ev) => {
      if (!opened) { opened = true; stopPolling(); }
      setConn('sse', 'live (SSE)');
      try { handleStatus(JSON.parse(ev.data)); } catch (e) { log(`bad status event: ${e.message}`, true); }
    };
    es.onerror = () => {
      if (!opened || es.readyState === EventSource.CLOSED) {
        // No event stream (or it ended for good): poll, and try the stream again later.
        es.close();
        es = null;
        startPolling();
        setTimeout(startSse, SSE_RETRY_MS);
      } else {
        setConn('off', 'reconnecting…');
      }
    };
  }

  function stopPolling() {
    if (pollTimer !== null) { clearTimeout(pollTimer); pollTimer = null; }
  }

  function startPolling() {
    if (pollTimer !== null) return;
    const tick = async () => {
      try {
        handleStatus(await api('GET', '/status'));
        if (app.transport !== 'sse') setConn('poll', `polling /status (${POLL_MS} ms)`);
      } catch (e) {
        setConn('off', 'daemon unreachable');
      }
      if (pollTimer !== null) pollTimer = setTimeout(tick, POLL_MS);
    };
    pollTimer = setTimeout(tick, 0);
  }

  // ---- camera frames --------------------------------------------------------------
  let frameUrl = null;
  let frameTimes = [];

  async function frameLoop() {
    const fps = Number($('frame-rate').value);
    if (!fps) { setTimeout(frameLoop, 500); return; }
    const started = performance.now();
    let delay = 1000 / fps;
    try {
      const res = await fetch('/frame.jpg', { cache: 'no-store', headers: headers() });
      if (!res.ok) {
        let msg = res.statusText;
        try { const j = await res.json(); msg = j.message || j.error || msg; } catch (_) { /* not JSON */ }
        throw new Error(`${res.status} ${msg}`);
      }
      const blob = await res.blob();
      const url = URL.createObjectURL(blob);
      await new Promise((resolve, reject) => {
        const img = $('frame');
        img.onload = resolve;
        img.onerror = () => reject(new Error('frame did not decode'));
        img.src = url;
      });
      if (frameUrl) URL.revokeObjectURL(frameUrl);
      frameUrl = url;
      app.framesLoaded += 1;
      const img = $('frame');
      app.frameSize = { w: img.naturalWidth, h: img.naturalHeight };
      $('frame-missing').hidden = true;
      const now = performance.now();
      frameTimes.push(now);
      frameTimes = frameTimes.filter((t) => now - t < 3000);
      const rate = frameTimes.length > 1 ? (frameTimes.length - 1) / ((now - frameTimes[0]) / 1000) : 0;
      $('frame-info').textContent = `${img.naturalWidth}×${img.naturalHeight} · ${rate.toFixed(1)} fps shown`;
      drawOverlay();
    } catch (e) {
      $('frame-missing').hidden = false;
      $('frame-missing').textContent = `no frame: ${e.message}`;
      $('frame-info').textContent = 'no frame';
      delay = 1000;
    }
    setTimeout(frameLoop, Math.max(0, delay - (performance.now() - started)));
  }

  // ---- homography overlay on the camera view ------------------------------------------
  function mat3(m) {
    if (!m) return null;
    const flat = Array.isArray(m[0]) ? m.flat() : m;
    return flat.length === 9 && flat.every(isNum) ? flat : null;
  }

  function invert3(m) {
    const [a, b, c, d, e, f, g, h, i] = m;
    const A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
    const det = a * A + b * B + c * C;
    if (!det) return null;
    return [A / det, -(b * i - c * h) / det, (b * f - c * e) / det,
      B / det, (a * i - c * g) / det, -(a * f - c * d) / det,
      C / det, -(a * h - b * g) / det, (a * e - b * d) / det];
  }

  function imageFromWorld(c) {
    if (!c || typeof c !== 'object') return null;
    const direct = mat3(c.image_from_world);
    if (direct) return direct;
    const inv = mat3(c.world_from_image || c.homography);
    return inv ? invert3(inv) : null;
  }

  function drawOverlay() {
    const cv = $('frame-overlay');
    const size = app.frameSize;
    const H = imageFromWorld(app.status && app.status.calibration);
    const want = $('grid-overlay').checked;
    $('grid-note').textContent = want && !H ? '(no homography in /status.calibration)' : '';
    if (!size) return;
    if (cv.width !== size.w || cv.height !== size.h) { cv.width = size.w; cv.height = size.h; }
    const ctx = cv.getContext('2d');
    ctx.clearRect(0, 0, cv.width, cv.height);
    if (!want || !H) return;
    const proj = (x, y) => {
      const w = H[6] * x + H[7] * y + H[8];
      return [(H[0] * x + H[1] * y + H[2]) / w, (H[3] * x + H[4] * y + H[5]) / w];
    };
    const { min_m: lo, max_m: hi } = app.tank;
    const step = 0.05;
    ctx.lineWidth = Math.max(1, size.w / 640);
    const line = (x0, y0, x1, y1) => {
      // Straight in the world stays straight under a homography: two ends suffice.
      const [u0, v0] = proj(x0, y0);
      const [u1, v1] = proj(x1, y1);
      ctx.beginPath(); ctx.moveTo(u0, v0); ctx.lineTo(u1, v1); ctx.stroke();
    };
    for (let x = Math.ceil(lo[0] / step) * step; x <= hi[0] + 1e-9; x += step) {
      ctx.strokeStyle = Math.abs(x) < 1e-9 ? 'rgba(255,80,80,.9)' : 'rgba(0,255,255,.35)';
      line(x, lo[1], x, hi[1]);
    }
    for (let y = Math.ceil(lo[1] / step) * step; y <= hi[1] + 1e-9; y += step) {
      ctx.strokeStyle = Math.abs(y) < 1e-9 ? 'rgba(80,255,80,.9)' : 'rgba(0,255,255,.35)';
      line(lo[0], y, hi[0], y);
    }
    ctx.strokeStyle = 'rgba(255,255,255,.9)';
    ctx.lineWidth *= 2;
    line(lo[0], lo[1], hi[0], lo[1]); line(hi[0], lo[1], hi[0], hi[1]);
    line(hi[0], hi[1], lo[0], hi[1]); line(lo[0], hi[1], lo[0], lo[1]);
  }

  // ---- floor view -----------------------------------------------------------------
  function computeView(cv) {
    const { min_m: lo, max_m: hi } = app.tank;
    const margin = 28; // CSS px around the tank, for the axis labels
    const w = cv.clientWidth || cv.width;
    const sx = (w - 2 * margin) / (hi[0] - lo[0]);
    // Height follows the tank's aspect ratio.
    const h = Math.round((hi[1] - lo[1]) * sx + 2 * margin);
    const scale = sx; // px per metre
    return {
      w, h, scale, margin, lo, hi,
      toCanvas: (x, y) => [margin + (x - lo[0]) * scale, h - margin - (y - lo[1]) * scale],
      toWorld: (px, py) => [lo[0] + (px - margin) / scale, lo[1] + (h - margin - py) / scale],
    };
  }

  function limbAngles(s) {
    const a = s && s.robot && s.robot.limb_angles_deg;
    return Array.isArray(a) && a.length === LIMBS && a.every(isNum) ? a : DEFAULT_LIMB_PHI_DEG;
  }

  function drawFloor() {
    const cv = $('floor');
    const dpr = window.devicePixelRatio || 1;
    const v = computeView(cv);
    app.view = v;
    if (cv.width !== Math.round(v.w * dpr) || cv.height !== Math.round(v.h * dpr)) {
      cv.width = Math.round(v.w * dpr);
      cv.height = Math.round(v.h * dpr);
      cv.style.height = `${v.h}px`;
    }
    const ctx = cv.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, v.w, v.h);
    const { lo, hi } = v;
    const [x0, y0] = v.toCanvas(lo[0], hi[1]);
    const [x1, y1] = v.toCanvas(hi[0], lo[1]);

    // water + grid
    ctx.fillStyle = '#dcecf7';
    ctx.fillRect(x0, y0, x1 - x0, y1 - y0);
    ctx.lineWidth = 1;
    ctx.font = '10px system-ui, sans-serif';
    ctx.fillStyle = '#52606d';
    const grid = (step, style, labels) => {
      ctx.strokeStyle = style;
      ctx.beginPath();
      for (let x = Math.ceil(lo[0] / step - 1e-9) * step; x <= hi[0] + 1e-9; x += step) {
        const [px] = v.toCanvas(x, 0);
        ctx.moveTo(px, y0); ctx.lineTo(px, y1);
        if (labels) { ctx.textAlign = 'center'; ctx.fillText(axisLabel(x), px, y1 + 12); }
      }
      for (let y = Math.ceil(lo[1] / step - 1e-9) * step; y <= hi[1] + 1e-9; y += step) {
        const [, py] = v.toCanvas(0, y);
        ctx.moveTo(x0, py); ctx.lineTo(x1, py);
        if (labels) { ctx.textAlign = 'right'; ctx.fillText(axisLabel(y), x0 - 4, py + 3); }
      }
      ctx.stroke();
    };
    grid(0.05, 'rgba(82,96,109,.15)', false);
    grid(0.1, 'rgba(82,96,109,.35)', true);
    ctx.textAlign = 'left';
    ctx.fillText('x [m]', x1 - 24, y1 + 24);
    ctx.fillText('y [m]', 2, y0 - 8);

    // origin axes
    const [ox, oy] = v.toCanvas(0, 0);
    if (ox >= x0 && ox <= x1 && oy >= y0 && oy <= y1) {
      ctx.lineWidth = 2;
      ctx.strokeStyle = '#c62828'; ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ox + 0.05 * v.scale, oy); ctx.stroke();
      ctx.strokeStyle = '#1a7f37'; ctx.beginPath(); ctx.moveTo(ox, oy); ctx.lineTo(ox, oy - 0.05 * v.scale); ctx.stroke();
    }
    // tank outline
    ctx.lineWidth = 2.5;
    ctx.strokeStyle = '#1f2933';
    ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);

    const s = app.status;
    // goal path (floating goal) and goal
    if (app.goalPath.length > 1) {
      ctx.setLineDash([4, 4]);
      ctx.strokeStyle = '#b8860b';
      ctx.lineWidth = 1.5;
      polyline(ctx, v, app.goalPath);
      ctx.setLineDash([]);
    }
    const gp = goalPoint(s);
    if (gp) {
      const [gx, gy] = v.toCanvas(gp.x, gp.y);
      const tol = s && ([s.tolerance_m, s.goal && s.goal.tolerance_m, s.planner && s.planner.tolerance_m].find(isNum));
      if (isNum(tol)) {
        ctx.strokeStyle = 'rgba(184,134,11,.8)'; ctx.setLineDash([3, 3]); ctx.lineWidth = 1;
        ctx.beginPath(); ctx.arc(gx, gy, tol * v.scale, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
      }
      ctx.fillStyle = '#ffd400'; ctx.strokeStyle = '#7a5c00'; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.arc(gx, gy, 6, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(gx - 10, gy); ctx.lineTo(gx + 10, gy); ctx.moveTo(gx, gy - 10); ctx.lineTo(gx, gy + 10); ctx.stroke();
    }

    drawWaypoints(ctx, v, s);

    // path history
    if (app.path.length > 1) {
      ctx.strokeStyle = '#0b6bcb'; ctx.lineWidth = 2;
      polyline(ctx, v, app.path);
      ctx.fillStyle = '#0b6bcb';
      for (const p of app.path) { const [px, py] = v.toCanvas(p.x, p.y); ctx.fillRect(px - 1.5, py - 1.5, 3, 3); }
    }

    // robot
    const p = s && s.pose;
    if (p && isNum(p.x_m) && isNum(p.y_m) && isNum(p.theta_deg)) {
      const on = maskBits(s.safety && s.safety.on_mask);
      const [rx, ry] = v.toCanvas(p.x_m, p.y_m);
      const th = (p.theta_deg * Math.PI) / 180;
      const stale = isNum(p.age_ms) && p.age_ms > 1000;
      limbAngles(s).forEach((phi, limb) => {
        const a = th + (phi * Math.PI) / 180;
        const limbOn = (on >>> (limb * SPRINGS)) & 0xf;
        ctx.strokeStyle = limbOn ? '#ff9800' : limb === 0 ? '#0b6bcb' : '#5b6b7a';
        ctx.lineWidth = limb === 0 ? 6 : 5;
        ctx.lineCap = 'round';
        ctx.beginPath();
        ctx.moveTo(rx + Math.cos(a) * BODY_R_M * v.scale * 0.8, ry - Math.sin(a) * BODY_R_M * v.scale * 0.8);
        ctx.lineTo(rx + Math.cos(a) * (BODY_R_M + LIMB_LEN_M) * v.scale, ry - Math.sin(a) * (BODY_R_M + LIMB_LEN_M) * v.scale);
        ctx.stroke();
        if (limb === 0) {
          ctx.fillStyle = '#0b6bcb'; ctx.font = 'bold 11px system-ui, sans-serif'; ctx.textAlign = 'center';
          const r = (BODY_R_M + LIMB_LEN_M) * v.scale + 9;
          ctx.fillText('0', rx + Math.cos(a) * r, ry - Math.sin(a) * r + 4);
        }
      });
      ctx.lineCap = 'butt';
      ctx.fillStyle = stale ? '#9aa5b1' : '#e86f9a';
      ctx.strokeStyle = '#7a2944'; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.arc(rx, ry, BODY_R_M * v.scale, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      // heading arrow
      ctx.strokeStyle = '#111'; ctx.fillStyle = '#111'; ctx.lineWidth = 2;
      const hx = rx + Math.cos(th) * BODY_R_M * v.scale * 1.6;
      const hy = ry - Math.sin(th) * BODY_R_M * v.scale * 1.6;
      ctx.beginPath(); ctx.moveTo(rx, ry); ctx.lineTo(hx, hy); ctx.stroke();
      ctx.beginPath();
      ctx.moveTo(hx, hy);
      ctx.lineTo(hx - Math.cos(th - 0.4) * 7, hy + Math.sin(th - 0.4) * 7);
      ctx.lineTo(hx - Math.cos(th + 0.4) * 7, hy + Math.sin(th + 0.4) * 7);
      ctx.closePath(); ctx.fill();
    }

    // cursor
    if (app.hover) {
      const [hx, hy] = v.toCanvas(app.hover[0], app.hover[1]);
      ctx.strokeStyle = 'rgba(31,41,51,.5)'; ctx.lineWidth = 1;
      ctx.beginPath(); ctx.arc(hx, hy, 5, 0, 2 * Math.PI); ctx.stroke();
    }
  }

  // ---- goals: lifecycle feedback, results and waypoints ------------------------------
  // The draft waypoints (floor clicks in waypoint mode), sent with PUT /mission.
  const wpDraft = [];

  function planWaypoints(plan) {
    if (!plan) return [];
    if (plan.kind === 'mission' && Array.isArray(plan.waypoints)) return plan.waypoints;
    return [];
  }

  function renderGoals(s, prev) {
    const fb = s.goal_feedback;
    const el = $('goal-active');
    if (!fb) {
      const last = s.last_goal;
      el.textContent = last ? `no goal · last #${last.id} ${last.outcome}${last.reason ? ' (' + last.reason + ')' : ''}` : 'no goal';
    } else {
      const wps = planWaypoints(fb.plan);
      const parts = [`#${fb.id} ${fb.plan.kind}${fb.tag ? ' [' + fb.tag + ']' : ''}`, fb.state];
      if (wps.length) parts.push(`waypoint ${fb.active_waypoint + 1}/${wps.length}${fb.laps ? ` · lap ${fb.laps + 1}` : ''}`);
      if (isNum(fb.distance_m)) parts.push(`${(fb.distance_m * 100).toFixed(1)} cm to go`);
      parts.push(`${fb.primitives} primitives`, `${fmt(fb.elapsed_s, 1)} s`);
      if (isNum(fb.eta_s)) parts.push(`ETA ${fmt(fb.eta_s, 0)} s`);
      if (isNum(fb.dwell_remaining_s)) parts.push(`dwell ${fmt(fb.dwell_remaining_s, 1)} s`);
      if (fb.result) parts.push(`ended ${fb.result.outcome}`);
      el.textContent = parts.join(' · ');
    }
    const lastId = s.last_goal ? s.last_goal.id : null;
    const prevId = prev && prev.last_goal ? prev.last_goal.id : null;
    if (lastId !== null && (lastId !== prevId || !app.goalsLoaded)) {
      app.goalsLoaded = true;
      const g = s.last_goal;
      log(`goal #${g.id} ${g.outcome}${g.reason ? ': ' + g.reason : ''} after ${g.primitives} primitives, ${fmt(g.elapsed_s, 1)} s`);
      loadGoalResults();
    }
  }

  async function loadGoalResults() {
    let data;
    try { data = await api('GET', '/goals'); } catch (e) { return; }
    const rows = (data && Array.isArray(data.goals) ? data.goals.slice() : []).reverse();
    const body = $('goal-results').tBodies[0];
    body.textContent = '';
    for (const g of rows) {
      const tr = document.createElement('tr');
      const cells = [
        `#${g.id}`, g.plan ? g.plan.kind : '?', g.outcome + (g.reason ? ` (${g.reason})` : ''),
        String(g.primitives), `${fmt(g.elapsed_s, 1)} s`,
        isNum(g.final_distance_m) ? `${(g.final_distance_m * 100).toFixed(1)} cm` : '—',
      ];
      cells.forEach((c, i) => {
        const td = document.createElement('td');
        td.textContent = c;
        if (i === 2) td.className = `outcome-${/^[a-z]+$/.test(g.outcome) ? g.outcome : 'unknown'}`;
        tr.appendChild(td);
      });
      body.appendChild(tr);
    }
  }

  function renderWpDraft() {
    const ol = $('wp-list');
    ol.textContent = '';
    for (const w of wpDraft) {
      const li = document.createElement('li');
      li.textContent = `(${fmt(w.x_m)}, ${fmt(w.y_m)}) m${isNum(w.tolerance_m) ? ` ±${fmt(w.tolerance_m)}` : ''}${w.dwell_s ? ` · dwell ${w.dwell_s} s` : ''}`;
      ol.appendChild(li);
    }
    $('wp-run').disabled = wpDraft.length === 0;
  }

  // In waypoint mode a floor click adds a draft waypoint instead of setting a goal.
  function addWaypointFromClick(x, y) {
    if (!$('wp-mode').checked) return false;
    const w = { x_m: x, y_m: y, dwell_s: Math.max(0, Number($('wp-dwell').value) || 0) };
    const tol = Number($('wp-tol').value);
    if ($('wp-tol').value !== '' && isNum(tol) && tol > 0) w.tolerance_m = tol;
    wpDraft.push(w);
    renderWpDraft();
    drawFloor();
    return true;
  }

  function drawWaypoints(ctx, v, s) {
    const fb = s && s.goal_feedback;
    const active = fb ? planWaypoints(fb.plan) : [];
    const draw = (wps, style, activeIdx) => {
      if (!wps.length) return;
      ctx.setLineDash([6, 4]); ctx.strokeStyle = style; ctx.lineWidth = 1.5;
      polyline(ctx, v, wps.map((w) => ({ x: w.x_m, y: w.y_m })));
      ctx.setLineDash([]);
      wps.forEach((w, i) => {
        const [px, py] = v.toCanvas(w.x_m, w.y_m);
        const done = activeIdx !== null && i < activeIdx;
        const isActive = activeIdx === i;
        const tol = isNum(w.tolerance_m) ? w.tolerance_m : (isActive && fb ? fb.tolerance_m : null);
        if (isNum(tol)) {
          ctx.strokeStyle = style; ctx.lineWidth = 1;
          ctx.beginPath(); ctx.arc(px, py, tol * v.scale, 0, 2 * Math.PI); ctx.stroke();
        }
        ctx.fillStyle = isActive ? '#ffd400' : done ? '#9aa5b1' : '#ffffff';
        ctx.strokeStyle = style; ctx.lineWidth = isActive ? 2.5 : 1.5;
        ctx.beginPath(); ctx.arc(px, py, 8, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
        ctx.fillStyle = '#1f2933'; ctx.font = 'bold 10px system-ui, sans-serif'; ctx.textAlign = 'center';
        ctx.fillText(String(i + 1), px, py + 3.5);
      });
      ctx.textAlign = 'left';
    };
    draw(active, '#6a3fb5', fb && !fb.result ? fb.active_waypoint : (fb ? active.length : null));
    draw(wpDraft, 'rgba(106,63,181,.55)', null);
    // For tests and scripts: what the floor view shows.
    cvData(v, active);
  }

  function cvData(v, active) {
    const cv = $('floor');
    cv.dataset.waypoints = String(active.length);
    cv.dataset.draftWaypoints = String(wpDraft.length);
  }

  function initGoals() {
    $('wp-clear').addEventListener('click', () => { wpDraft.length = 0; renderWpDraft(); drawFloor(); });
    $('wp-run').addEventListener('click', async () => {
      if (!wpDraft.length) return;
      const body = { waypoints: wpDraft.slice(), loop: $('wp-loop').checked };
      const data = await action(`mission of ${wpDraft.length} waypoints`, 'PUT', '/mission', body);
      if (data) { wpDraft.length = 0; renderWpDraft(); drawFloor(); }
    });
    renderWpDraft();
  }

  // ---- experiment: the operator's "ready" (GET /experiment, POST /experiment/ready)
  async function pollExperiment() {
    let e = null;
    try { e = await api('GET', '/experiment'); } catch (err) { e = null; }
    const box = $('experiment-ready');
    const waiting = !!(e && e.waiting_for_ready);
    box.hidden = !waiting;
    if (waiting) {
      $('experiment-trial').textContent =
        `experiment ${e.experiment || ''} waits: put the robot at the start of ${e.trial || 'the next trial'}`;
    }
  }

  function initExperiment() {
    $('ready').addEventListener('click', async () => {
      const data = await action('ready', 'POST', '/experiment/ready');
      if (data) $('experiment-ready').hidden = true;
    });
    pollExperiment();
    setInterval(pollExperiment, 1000);
  }

  // Tick label with no "-0.0".
  function axisLabel(v) {
    const s = v.toFixed(1);
    return s === '-0.0' ? '0.0' : s;
  }

  function polyline(ctx, v, pts) {
    ctx.beginPath();
    pts.forEach((q, i) => { const [px, py] = v.toCanvas(q.x, q.y); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
    ctx.stroke();
  }

  function floorPoint(ev) {
    const cv = $('floor');
    const r = cv.getBoundingClientRect();
    if (!app.view) return null;
    const [x, y] = app.view.toWorld(ev.clientX - r.left, ev.clientY - r.top);
    const { lo, hi } = app.view;
    return { x, y, inside: x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1] };
  }

  // ---- primitives -----------------------------------------------------------------
  async function loadPrimitives() {
    const sel = $('prim-select');
    try {
      const data = await api('GET', '/primitives');
      const list = Array.isArray(data) ? data : (data && (data.primitives || data.items)) || [];
      sel.innerHTML = '';
      for (const p of list) {
        const name = typeof p === 'string' ? p : p.name;
        if (name === undefined) continue;
        const opt = document.createElement('option');
        opt.value = name;
        const extra = typeof p === 'object'
          ? [isNum(p.phi_deg) ? `φ ${p.phi_deg}°` : '', isNum(p.duration_ms) ? `${(p.duration_ms / 1000).toFixed(2)} s` : '',
            isNum(p.duration_s) ? `${p.duration_s.toFixed(2)} s` : ''].filter(Boolean).join(', ')
          : '';
        opt.textContent = extra ? `${name} (${extra})` : name;
        sel.appendChild(opt);
      }
      if (!sel.options.length) sel.innerHTML = '<option value="">none configured</option>';
    } catch (e) {
      sel.innerHTML = '<option value="">unavailable</option>';
      log(e.message, true);
    }
  }

  // ---- wiring ---------------------------------------------------------------------
  function init() {
    buildLamps();
    const tok = $('token');
    tok.value = token();
    tok.addEventListener('change', () => {
      localStorage.setItem(TOKEN_KEY, tok.value.trim());
      log(tok.value.trim() ? 'API token set' : 'API token cleared');
    });

    $('stop').addEventListener('click', () => action('stop', 'POST', '/stop'));
    $('resume').addEventListener('click', () => action('resume', 'POST', '/resume'));
    $('follow').addEventListener('click', () => action('follow goal marker', 'PUT', '/goal', { follow: 'goal_marker' }));
    $('clear-goal').addEventListener('click', () => action('clear goal', 'DELETE', '/goal'));
    $('calibrate').addEventListener('click', () => action('recalibrate', 'POST', '/calibrate'));
    $('clear-path').addEventListener('click', () => { app.path = []; app.goalPath = []; drawFloor(); });
    $('goal-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      const x = Number($('goal-x').value);
      const y = Number($('goal-y').value);
      action(`goal (${fmt(x)}, ${fmt(y)}) m`, 'PUT', '/goal', { x_m: x, y_m: y });
    });
    $('prim-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      const name = $('prim-select').value;
      if (!name) { log('no primitive selected', true); return; }
      action(`run ${name}`, 'POST', `/primitives/${encodeURIComponent(name)}/run`);
    });
    document.addEventListener('keydown', (ev) => {
      if (ev.key === 'Escape') { ev.preventDefault(); action('stop (Esc)', 'POST', '/stop'); }
    });

    const floor = $('floor');
    floor.addEventListener('mousemove', (ev) => {
      const p = floorPoint(ev);
      if (!p) return;
      $('cursor').textContent = `x ${p.x.toFixed(3)} m, y ${p.y.toFixed(3)} m${p.inside ? '' : ' (outside the tank)'}`;
      app.hover = p.inside ? [p.x, p.y] : null;
      drawFloor();
    });
    floor.addEventListener('mouseleave', () => { app.hover = null; drawFloor(); });
    floor.addEventListener('click', (ev) => {
      const p = floorPoint(ev);
      if (!p) return;
      if (!p.inside) { log(`(${p.x.toFixed(3)}, ${p.y.toFixed(3)}) m is outside the tank; no goal set`, true); return; }
      const x = Math.round(p.x * 1000) / 1000;
      const y = Math.round(p.y * 1000) / 1000;
      if (addWaypointFromClick(x, y)) return;
      $('goal-x').value = x; $('goal-y').value = y;
      action(`goal (${x.toFixed(3)}, ${y.toFixed(3)}) m`, 'PUT', '/goal', { x_m: x, y_m: y });
    });
    $('grid-overlay').addEventListener('change', drawOverlay);
    window.addEventListener('resize', drawFloor);

    initGoals();
    initExperiment();
    drawFloor();
    startSse();
    frameLoop();
    loadPrimitives();
  }

  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', init);
  else init();
})();
