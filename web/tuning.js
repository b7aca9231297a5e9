// brittlestar live page: the colour-tuning panel. Plain ES2020, no build step.
//
// It shows the daemon's raw (un-annotated) camera frame, GET /tune-colors/frame.png.
// A click on a pixel reads its HSV (GET /tune-colors/pixel?x=&y=); a drag over a
// marker asks POST /tune-colors for a proposed colour class (the same code as
// `brittlestar tune-colors`), shows its thresholds and TOML lines, and overlays in
// magenta every pixel of the shown frame those thresholds accept (HSV computed here
// exactly as the tracker computes it). Nothing is applied: the lab pastes the lines
// into its config and restarts the daemon.
'use strict';

(function () {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = 'brittlestar.token'; // the header field's, as app.js keeps it
  const CLICK_PX = 3; // a drag shorter than this (frame pixels) is a click

  const state = {
    frame: null,      // { w, h, seq, data: Uint8ClampedArray RGBA }
    pixel: null,      // last GET /tune-colors/pixel answer
    proposal: null,   // last POST /tune-colors answer
    error: null,      // last error message of the panel
    overlayCount: 0,  // pixels the proposal accepts on the shown frame
    busy: false,
  };
  window.brittlestar = window.brittlestar || {};
  window.brittlestar.tuning = state; // for the browser test and the console

  function headers(extra = {}) {
    const h = Object.assign({ accept: 'application/json' }, extra);
    const t = (localStorage.getItem(TOKEN_KEY) || '').trim();
    if (t) h.authorization = `Bearer ${t}`;
    return h;
  }

  async function call(method, path, body) {
    const init = { method, cache: 'no-store', headers: headers(body ? { 'content-type': 'application/json' } : {}) };
    if (body) init.body = JSON.stringify(body);
    const res = await fetch(path, init);
    const text = await res.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
    if (!res.ok) {
      const msg = (data && data.error) || res.statusText;
      throw new Error(`${res.status} ${msg}`);
    }
    return data;
  }

  function say(msg, isErr = false) {
    const el = $('tune-msg');
    el.textContent = msg;
    el.className = isErr ? 'err small' : 'muted small';
    state.error = isErr ? msg : null;
  }

  // BGR -> HSV exactly as the tracker (and OpenCV's 8-bit cvtColor) computes it:
  // src/vision/tracker.rs `bgr_to_hsv`. H 0..179, S and V 0..255.
  function bgrToHsv(b, g, r) {
    const SHIFT = 12;
    const v = Math.max(b, g, r);
    const diff = v - Math.min(b, g, r);
    const sdiv = v === 0 ? 0 : Math.round((255 << SHIFT) / v);
    const hdiv = diff === 0 ? 0 : Math.round((180 << SHIFT) / (6 * diff));
    const s = (diff * sdiv + (1 << (SHIFT - 1))) >> SHIFT;
    let h = v === r ? g - b : v === g ? b - r + 2 * diff : r - g + 4 * diff;
    h = (h * hdiv + (1 << (SHIFT - 1))) >> SHIFT;
    if (h < 0) h += 180;
    return [Math.min(255, Math.max(0, h)), Math.min(255, Math.max(0, s)), v];
  }

  function accepts(p, h, s, v) {
    const hueOk = p.hue_min <= p.hue_max ? h >= p.hue_min && h <= p.hue_max : h >= p.hue_min || h <= p.hue_max;
    return hueOk && s >= p.sat_min && v >= p.val_min;
  }

  // ---- the frame ------------------------------------------------------------------
  async function grab() {
    try {
      const res = await fetch('/tune-colors/frame.png', { cache: 'no-store', headers: headers() });
      if (!res.ok) {
        let msg = res.statusText;
        try { msg = (await res.json()).error || msg; } catch (_) { /* not JSON */ }
        throw new Error(`${res.status} ${msg}`);
      }
      const seq = Number(res.headers.get('x-frame-seq'));
      const bmp = await createImageBitmap(await res.blob());
      const c = $('tune-canvas');
      c.width = bmp.width; c.height = bmp.height;
      const o = $('tune-overlay');
      o.width = bmp.width; o.height = bmp.height;
      const ctx = c.getContext('2d', { willReadFrequently: true });
      ctx.drawImage(bmp, 0, 0);
      state.frame = { w: bmp.width, h: bmp.height, seq, data: ctx.getImageData(0, 0, bmp.width, bmp.height).data };
      c.dataset.seq = String(seq);
      $('tune-frame-info').textContent = `raw frame ${seq} · ${bmp.width}×${bmp.height}`;
      drawOverlay();
      say('click a pixel for its HSV; drag a box around one marker for its thresholds');
    } catch (e) {
      say(`no raw frame: ${e.message}`, true);
    }
  }

  // Canvas coordinates (frame pixels) of a mouse event.
  function framePoint(ev) {
    const c = $('tune-canvas');
    const r = c.getBoundingClientRect();
    const x = Math.floor(((ev.clientX - r.left) / r.width) * c.width);
    const y = Math.floor(((ev.clientY - r.top) / r.height) * c.height);
    return { x: Math.max(0, Math.min(c.width - 1, x)), y: Math.max(0, Math.min(c.height - 1, y)) };
  }

  // ---- overlay: the drag box and the accepted pixels ---------------------------------
  let dragBox = null;

  function drawOverlay() {
    const o = $('tune-overlay');
    const ctx = o.getContext('2d');
    ctx.clearRect(0, 0, o.width, o.height);
    const p = state.proposal;
    const f = state.frame;
    state.overlayCount = 0;
    if (p && f && $('tune-show').checked) {
      const out = ctx.createImageData(f.w, f.h);
      const d = f.data;
      let n = 0;
      for (let i = 0; i < d.length; i += 4) {
        const [h, s, v] = bgrToHsv(d[i + 2], d[i + 1], d[i]);
        if (accepts(p, h, s, v)) {
          out.data[i] = 255; out.data[i + 1] = 0; out.data[i + 2] = 255; out.data[i + 3] = 200;
          n += 1;
        }
      }
      ctx.putImageData(out, 0, 0);
      state.overlayCount = n;
      $('tune-count').textContent = `${n} px of this frame accepted`;
    } else {
      $('tune-count').textContent = '';
    }
    const b = dragBox || (p && state.lastBox);
    if (b) {
      ctx.strokeStyle = '#00e5ff';
      ctx.lineWidth = Math.max(1, o.width / 640);
      ctx.strokeRect(b.x + 0.5, b.y + 0.5, b.w, b.h);
    }
  }

  // ---- the endpoint -------------------------------------------------------------------
  async function readPixel(x, y) {
    try {
      const px = await call('GET', `/tune-colors/pixel?x=${x}&y=${y}`);
      state.pixel = px;
      const [h, s, v] = px.hsv;
      const [b, g, r] = px.bgr;
      $('tune-pixel').textContent = `(${x}, ${y}): H ${h} (${h * 2}°) S ${s} V ${v} · BGR ${b} ${g} ${r}`;
      say(`pixel (${x}, ${y}) of frame ${px.frame_seq}`);
    } catch (e) {
      say(`pixel (${x}, ${y}): ${e.message}`, true);
    }
  }

  async function propose(box) {
    state.lastBox = box;
    const body = { box, class: $('tune-class').value.trim() || 'tuned' };
    const margin = $('tune-margin').value;
    if (margin !== '') body.hue_margin = Number(margin);
    try {
      const p = await call('POST', '/tune-colors', body);
      state.proposal = p;
      const wraps = p.hue_min > p.hue_max ? ' (wraps through red)' : '';
      $('tune-result').textContent =
        `hue ${p.hue_min}..${p.hue_max}${wraps} · S ≥ ${p.sat_min} · V ≥ ${p.val_min} · area ${p.min_area_px}..${p.max_area_px} px ` +
        `· marker ${p.area_px} px at (${p.x_px.toFixed(1)}, ${p.y_px.toFixed(1)}) · frame ${p.frame_seq}`;
      $('tune-toml').textContent = p.toml;
      $('tune-copy').disabled = false;
      say('proposed: paste the lines into your config and restart the daemon (nothing is applied)');
    } catch (e) {
      state.proposal = null;
      $('tune-result').textContent = '—';
      $('tune-toml').textContent = '';
      $('tune-copy').disabled = true;
      say(`box ${box.x},${box.y},${box.w},${box.h}: ${e.message}`, true);
    }
    drawOverlay();
  }

  function init() {
    if (!$('tune-canvas')) return;
    const c = $('tune-canvas');
    let start = null;
    c.addEventListener('mousedown', (ev) => {
      if (!state.frame) return;
      ev.preventDefault();
      start = framePoint(ev);
    });
    c.addEventListener('mousemove', (ev) => {
      if (!start) return;
      const p = framePoint(ev);
      dragBox = { x: Math.min(start.x, p.x), y: Math.min(start.y, p.y), w: Math.abs(p.x - start.x) + 1, h: Math.abs(p.y - start.y) + 1 };
      drawOverlay();
    });
    window.addEventListener('mouseup', (ev) => {
      if (!start) return;
      const p = framePoint(ev);
      const s = start;
      start = null;
      dragBox = null;
      if (Math.abs(p.x - s.x) < CLICK_PX && Math.abs(p.y - s.y) < CLICK_PX) {
        readPixel(s.x, s.y);
      } else {
        propose({ x: Math.min(s.x, p.x), y: Math.min(s.y, p.y), w: Math.abs(p.x - s.x) + 1, h: Math.abs(p.y - s.y) + 1 });
      }
    });
    $('tune-grab').addEventListener('click', grab);
    $('tune-show').addEventListener('change', drawOverlay);
    $('tune-copy').addEventListener('click', async () => {
      try {
        await navigator.clipboard.writeText($('tune-toml').textContent);
        say('TOML lines copied');
      } catch (_) {
        // No clipboard (plain http off localhost): select the lines instead.
        const r = document.createRange();
        r.selectNodeContents($('tune-toml'));
        const sel = window.getSelection();
        sel.removeAllRanges(); sel.addRange(r);
        say('select-and-copy the highlighted lines (the browser refused the clipboard)');
      }
    });
    // The frame is fetched when the panel is opened (and on "grab frame").
    $('tune-panel').addEventListener('toggle', () => { if ($('tune-panel').open) grab(); });
  }

  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', init);
  else init();
})();
