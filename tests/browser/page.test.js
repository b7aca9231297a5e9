// Drives brittlestar's live page in Debian's headless Chromium through playwright-core.
//
//   BRITTLESTAR_URL=http://127.0.0.1:8080 node tests/browser/page.test.js
//
// Environment:
//   BRITTLESTAR_URL         the daemon (required)
//   BRITTLESTAR_TOKEN       API token, typed into the page's token field when set
//   BRITTLESTAR_SCREENSHOT  write a PNG of the page while a primitive runs
//   BRITTLESTAR_GOAL        "x,y" in metres for the click test (default 0.15,0.05)
//   BRITTLESTAR_SEEK_MS     how long to let it seek the clicked goal (default 1500)
//   BRITTLESTAR_EXPECT_TRANSPORT  "sse" or "poll": how status must reach the page
//   BRITTLESTAR_ALLOW_CONSOLE     a regex of console errors that are expected
//   BRITTLESTAR_WAYPOINTS   "1": also check the waypoint view (needs PUT /mission, GET /goal)
//   BRITTLESTAR_READY       "1": also check the experiment's "ready" button (needs PUT /experiment)
//   CHROMIUM                browser binary (default /usr/bin/chromium)
//
// Checks: the page loads without console errors; a camera frame is shown; status
// arrives (SSE, or the polling fallback); a click on the floor view sets a goal that
// GET /status then reports; the SMA lamps light up while a primitive runs by hand and
// go dark after it. Exits 0 only when every check passed.
'use strict';

const fs = require('fs');
const path = require('path');
const { check, until, launch, run } = require('./common');

const BASE = (process.env.BRITTLESTAR_URL || '').replace(/\/$/, '');
const TOKEN = process.env.BRITTLESTAR_TOKEN || '';
const SHOT = process.env.BRITTLESTAR_SCREENSHOT || '';
const [GX, GY] = (process.env.BRITTLESTAR_GOAL || '0.15,0.05').split(',').map(Number);
const EXE = process.env.CHROMIUM || '/usr/bin/chromium';
const SEEK_MS = Number(process.env.BRITTLESTAR_SEEK_MS || 1500);
const EXPECT_TRANSPORT = process.env.BRITTLESTAR_EXPECT_TRANSPORT || '';
const WAYPOINTS = process.env.BRITTLESTAR_WAYPOINTS === '1';
const READY = process.env.BRITTLESTAR_READY === '1';
const ALLOW_CONSOLE = process.env.BRITTLESTAR_ALLOW_CONSOLE ? new RegExp(process.env.BRITTLESTAR_ALLOW_CONSOLE) : null;

if (!BASE) {
  console.error('set BRITTLESTAR_URL to the daemon, e.g. http://127.0.0.1:8080');
  process.exit(2);
}

async function api(method, p, body) {
  const headers = { accept: 'application/json' };
  if (TOKEN) headers.authorization = `Bearer ${TOKEN}`;
  if (body !== undefined) headers['content-type'] = 'application/json';
  const res = await fetch(BASE + p, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await res.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  return { status: res.status, data };
}

async function main() {
  const { browser, close } = await launch(EXE);
  const consoleErrors = [];
  try {
    const page = browser.pages()[0] || await browser.newPage();
    page.on('console', (msg) => {
      if (msg.type() !== 'error') return;
      const at = msg.location() && msg.location().url;
      consoleErrors.push(`console: ${msg.text()}${at ? ` (${at})` : ''}`);
    });
    page.on('pageerror', (err) => consoleErrors.push(`page error: ${err.message}`));
    page.on('requestfailed', (req) => {
      // A frame fetch cut short by navigation/close is not a page fault.
      const f = req.failure();
      if (f && !/ERR_ABORTED/.test(f.errorText)) consoleErrors.push(`request failed: ${req.url()} ${f.errorText}`);
    });

    const res = await page.goto(BASE + '/', { waitUntil: 'load' });
    check('GET / serves the page', res && res.status() === 200, `status ${res && res.status()}`);
    if (TOKEN) {
      await page.fill('#token', TOKEN);
      await page.dispatchEvent('#token', 'change');
    }

    // Status arrives, by SSE or the polling fallback.
    const transport = await until('a status update in the page',
      () => page.evaluate(() => window.brittlestar.statusCount > 0 && window.brittlestar.transport), 10000);
    check('status reaches the page', !!transport && (!EXPECT_TRANSPORT || transport === EXPECT_TRANSPORT),
      `transport: ${transport}${EXPECT_TRANSPORT ? ` (expected ${EXPECT_TRANSPORT})` : ''}`);

    // A camera frame is shown.
    const frame = await until('a decoded camera frame',
      () => page.evaluate(() => {
        const img = document.getElementById('frame');
        return window.brittlestar.framesLoaded > 0 && img.naturalWidth > 0 ? `${img.naturalWidth}x${img.naturalHeight}` : false;
      }), 15000);
    check('a camera frame is shown', !!frame, frame);

    // A click on the floor view at (GX, GY) sets that goal.
    const target = await page.evaluate(([x, y]) => {
      const v = window.brittlestar.view;
      const r = document.getElementById('floor').getBoundingClientRect();
      const [px, py] = v.toCanvas(x, y);
      return { x: r.left + px, y: r.top + py, m_per_px: 1 / v.scale };
    }, [GX, GY]);
    await page.mouse.click(target.x, target.y);
    const tol = target.m_per_px + 0.0015; // one pixel, plus the page's mm rounding
    const goal = await until('GET /status to report the clicked goal', async () => {
      const s = await api('GET', '/status');
      const g = s.data && s.data.goal;
      return g && Math.abs(g.x_m - GX) <= tol && Math.abs(g.y_m - GY) <= tol ? g : false;
    }, 5000);
    check('a click on the floor sets the goal', !!goal, `clicked (${GX}, ${GY}) m, /status goal (${goal.x_m}, ${goal.y_m}) m`);
    await until('the page to show the goal', () => page.evaluate(() => /x 0\.\d+ m/.test(document.getElementById('goal').textContent)), 5000);

    // Let it seek for a moment so the floor view has a path, then clear the goal and
    // wait for idle: a primitive runs by hand only when idle.
    await page.waitForTimeout(SEEK_MS);
    if (SHOT) {
      // The picture for the docs: seeking the clicked goal, SMAs lit mid-primitive.
      await until('a lamp lit while seeking', () => page.evaluate(() => document.querySelectorAll('#lamps .lamp.on').length > 0), 10000, 20)
        .catch(() => console.log('(screenshot taken with every lamp dark)'));
      fs.mkdirSync(path.dirname(SHOT), { recursive: true });
      await page.screenshot({ path: SHOT, fullPage: true });
      console.log(`screenshot: ${SHOT}`);
    }
    await page.click('#clear-goal');
    await until('state idle after clearing the goal', async () => {
      const s = await api('GET', '/status');
      return s.data && s.data.goal === null && s.data.state === 'idle';
    }, 20000, 200);
    await until('the page to show no lamp on', () => page.evaluate(() => document.querySelectorAll('#lamps .lamp.on').length === 0), 10000);

    if (WAYPOINTS) {
      // Waypoint mode: two floor clicks make a draft, "run waypoints" sends PUT /mission,
      // and the floor view and the goals panel show the active waypoint.
      const pts = [[GX, GY], [GX, -GY]];
      await page.check('#wp-mode');
      for (const [x, y] of pts) {
        const t = await page.evaluate(([x, y]) => {
          const v = window.brittlestar.view;
          const r = document.getElementById('floor').getBoundingClientRect();
          const [px, py] = v.toCanvas(x, y);
          return { x: r.left + px, y: r.top + py };
        }, [x, y]);
        await page.mouse.click(t.x, t.y);
      }
      const draft = await page.evaluate(() => document.querySelectorAll('#wp-list li').length);
      check('floor clicks in waypoint mode add draft waypoints', draft === 2, `${draft} in the draft`);
      await page.click('#wp-run');
      const g = await until('GET /goal to report the mission', async () => {
        const r = await api('GET', '/goal');
        const a = r.data && r.data.active;
        return a && a.plan && a.plan.kind === 'mission' && a.plan.waypoints.length === 2 ? a : false;
      }, 5000);
      check('"run waypoints" starts a mission of them', !!g, g ? `goal #${g.id}` : '');
      const shown = await until('the floor view and panel to show the waypoints', () => page.evaluate(() => {
        const cv = document.getElementById('floor');
        const text = document.getElementById('goal-active').textContent;
        return cv.dataset.waypoints === '2' && /waypoint 1\/2/.test(text) ? text : false;
      }), 5000);
      check('the page shows the active waypoint', !!shown, shown || '');
      await page.uncheck('#wp-mode');
      await page.click('#clear-goal');
      const done = await until('the mission cancelled', async () => {
        const r = await api('GET', '/goal');
        return r.data && r.data.active === null && r.data.last && r.data.last.outcome === 'cancelled' ? r.data.last : false;
      }, 20000, 200);
      check('clearing ends the mission cancelled', !!done);
      const row = await until('the results table to list it', () => page.evaluate(() => {
        const td = document.querySelector('#goal-results tbody tr td:nth-child(3)');
        return td && /cancelled/.test(td.textContent) ? td.textContent : false;
      }), 5000);
      check('the results table shows the last goal', !!row, row || '');
      await until('state idle again', async () => {
        const s = await api('GET', '/status');
        return s.data && s.data.state === 'idle';
      }, 20000, 200);
    }

    if (READY) {
      // An experiment runner waits for the operator: the page shows "ready"; a click
      // answers it (POST /experiment/ready) and the button goes away.
      const hiddenBefore = await page.evaluate(() => document.getElementById('experiment-ready').hidden);
      check('no ready button while nothing waits', hiddenBefore === true);
      const w = await api('PUT', '/experiment', { waiting: true, experiment: 'pagetest', trial: 'pagetest-t0-r0' });
      check('PUT /experiment starts a wait', w.status === 200 && w.data && w.data.waiting_for_ready === true, JSON.stringify(w.data));
      const shown = await until('the ready button', () => page.evaluate(() => {
        const box = document.getElementById('experiment-ready');
        return !box.hidden && box.offsetParent !== null ? document.getElementById('experiment-trial').textContent : false;
      }), 5000);
      check('the page shows the ready button while an experiment waits', /pagetest-t0-r0/.test(shown || ''), shown || '');
      await page.click('#ready');
      const got = await until('GET /experiment to say ready', async () => {
        const r = await api('GET', '/experiment');
        return r.data && r.data.ready === true && r.data.waiting_for_ready === false ? r.data : false;
      }, 5000);
      check('the ready button answers the waiting experiment', !!got);
      const gone = await until('the button to go away', () => page.evaluate(() => document.getElementById('experiment-ready').hidden), 5000);
      check('the ready button hides once answered', !!gone);
    }

    // Watch the lamps from inside the page, run the first primitive, see them change.
    await page.evaluate(() => {
      const seen = (window.__lampLog = []);
      const sample = () => {
        const on = [...document.querySelectorAll('#lamps .lamp.on')].map((e) => Number(e.dataset.sma));
        const key = on.join(',');
        if (!seen.length || seen[seen.length - 1] !== key) seen.push(key);
        window.__lampRaf = requestAnimationFrame(sample);
      };
      sample();
    });
    const prim = await until('the primitive list', () => page.evaluate(() => {
      const sel = document.getElementById('prim-select');
      return sel.value ? sel.value : false;
    }), 5000);
    await page.click('#prim-run');
    await until('an SMA lamp to light', () => page.evaluate(() => document.querySelectorAll('#lamps .lamp.on').length > 0), 10000, 20);
    await until('every lamp dark after the primitive', () => page.evaluate(() => {
      const log = window.__lampLog;
      return log.length >= 3 && log[log.length - 1] === '' ? true : false;
    }), 20000, 50);
    const lampLog = await page.evaluate(() => { cancelAnimationFrame(window.__lampRaf); return window.__lampLog; });
    const distinctOn = new Set(lampLog.filter((k) => k)).size;
    check('the SMA lamps change while a primitive runs', distinctOn >= 1,
      `${prim}: ${lampLog.length} lamp states, ${distinctOn} distinct with SMAs on (first: ${lampLog.find((k) => k)})`);

    const status = await api('GET', '/status');
    check('GET /status after the primitive reports it', status.status === 200 && status.data && status.data.primitives_run >= 1,
      `primitives_run ${status.data && status.data.primitives_run}, last ${JSON.stringify(status.data && status.data.last_primitive)}`);
  } finally {
    await close();
  }
  const allowed = consoleErrors.filter((e) => ALLOW_CONSOLE && ALLOW_CONSOLE.test(e));
  const unexpected = consoleErrors.filter((e) => !allowed.includes(e));
  check('no console errors, page errors or failed requests', unexpected.length === 0,
    unexpected.join(' | ') + (allowed.length ? ` (${allowed.length} expected: ${allowed[0]})` : ''));
}

run(main);
