// Drives the page's colour-tuning panel (web/tuning.js) in Debian's headless Chromium
// through playwright-core, against a daemon on the simulator.
//
//   BRITTLESTAR_URL=http://127.0.0.1:8080 BRITTLESTAR_MARKER=x,y,r \
//   BRITTLESTAR_BACKGROUND=x,y,w,h node tests/browser/tuning.test.js
//
// Environment:
//   BRITTLESTAR_URL         the daemon (required)
//   BRITTLESTAR_TOKEN       API token, typed into the page's token field when set
//   BRITTLESTAR_MARKER      "x,y,r": a marker's centre and a box half-side, in pixels of
//                           the raw frame (required)
//   BRITTLESTAR_BACKGROUND  "x,y,w,h": a box over bare floor (required)
//   CHROMIUM                browser binary (default /usr/bin/chromium)
//
// Checks, with the mouse on the panel's canvas: opening the panel shows a raw frame; a
// click on the marker's centre shows that pixel's HSV; a drag around the marker shows
// a proposal (thresholds, TOML lines) whose hue range holds the clicked pixel and whose
// overlay accepts about the marker's area; a drag over bare floor shows the daemon's
// refusal and no proposal. Prints `TUNING_PROPOSAL {json}` for the Rust side, which
// runs the tracker with it. Exits 0 only when every check passed.
'use strict';

const { check, until, launch, run } = require('./common');

const BASE = (process.env.BRITTLESTAR_URL || '').replace(/\/$/, '');
const TOKEN = process.env.BRITTLESTAR_TOKEN || '';
const EXE = process.env.CHROMIUM || '/usr/bin/chromium';
const MARKER = (process.env.BRITTLESTAR_MARKER || '').split(',').map(Number);
const BACKGROUND = (process.env.BRITTLESTAR_BACKGROUND || '').split(',').map(Number);

if (!BASE || MARKER.length !== 3 || BACKGROUND.length !== 4 || [...MARKER, ...BACKGROUND].some((v) => !Number.isFinite(v))) {
  console.error('set BRITTLESTAR_URL, BRITTLESTAR_MARKER=x,y,r and BRITTLESTAR_BACKGROUND=x,y,w,h');
  process.exit(2);
}

async function main() {
  const { browser, close } = await launch(EXE);
  const problems = [];
  try {
    const page = browser.pages()[0] || await browser.newPage();
    page.on('console', (msg) => {
      // The refused background box is answered 422 on purpose; the browser logs it.
      if (msg.type() === 'error' && !/status of 422/.test(msg.text())) problems.push(`console: ${msg.text()}`);
    });
    page.on('pageerror', (err) => problems.push(`page error: ${err.message}`));

    const res = await page.goto(BASE + '/', { waitUntil: 'load' });
    check('GET / serves the page', res && res.status() === 200, `status ${res && res.status()}`);
    if (TOKEN) {
      await page.fill('#token', TOKEN);
      await page.dispatchEvent('#token', 'change');
    }
    await page.click('#tune-panel summary');
    const seq = await until('a raw frame in the tuning panel',
      () => page.evaluate(() => window.brittlestar.tuning.frame && window.brittlestar.tuning.frame.seq), 15000);
    const size = await page.evaluate(() => [window.brittlestar.tuning.frame.w, window.brittlestar.tuning.frame.h]);
    check('opening the panel shows a raw frame', !!seq, `frame ${seq}, ${size[0]}x${size[1]}`);

    // Frame pixel -> page coordinates on the (CSS-scaled) canvas.
    const at = (x, y) => page.evaluate(([fx, fy]) => {
      const c = document.getElementById('tune-canvas');
      const r = c.getBoundingClientRect();
      return { x: r.left + ((fx + 0.5) * r.width) / c.width, y: r.top + ((fy + 0.5) * r.height) / c.height };
    }, [x, y]);
    const drag = async (x0, y0, x1, y1) => {
      const a = await at(x0, y0);
      const b = await at(x1, y1);
      await page.mouse.move(a.x, a.y);
      await page.mouse.down();
      await page.mouse.move((a.x + b.x) / 2, (a.y + b.y) / 2, { steps: 3 });
      await page.mouse.move(b.x, b.y, { steps: 3 });
      await page.mouse.up();
    };

    const [mx, my, mr] = MARKER;
    const cx = Math.round(mx);
    const cy = Math.round(my);
    await page.locator('#tune-canvas').scrollIntoViewIfNeeded();
    const c = await at(cx, cy);
    await page.mouse.click(c.x, c.y);
    const px = await until('the clicked pixel\'s HSV', () => page.evaluate(() => window.brittlestar.tuning.pixel), 5000);
    const shown = await page.textContent('#tune-pixel');
    // The browser may round the mouse position to a CSS pixel: within one frame pixel.
    check('a click shows that pixel\'s HSV', Math.abs(px.x - cx) <= 1 && Math.abs(px.y - cy) <= 1 && shown.includes(`H ${px.hsv[0]} `),
      `(${px.x}, ${px.y}) hsv ${px.hsv} · "${shown}"`);

    await drag(cx - mr, cy - mr, cx + mr, cy + mr);
    const p = await until('a proposal for the marker', () => page.evaluate(() => window.brittlestar.tuning.proposal), 10000);
    const toml = await page.textContent('#tune-toml');
    const result = await page.textContent('#tune-result');
    check('a drag around the marker shows a proposal and its TOML lines',
      toml.includes('[[vision.classes]]') && toml.includes(`hue_min = ${p.hue_min}`) && result.includes(`hue ${p.hue_min}..${p.hue_max}`),
      result);
    const [h] = px.hsv;
    const inHue = p.hue_min <= p.hue_max ? h >= p.hue_min && h <= p.hue_max : h >= p.hue_min || h <= p.hue_max;
    check('the proposal accepts the clicked marker pixel', inHue && px.hsv[1] >= p.sat_min && px.hsv[2] >= p.val_min,
      `pixel hsv ${px.hsv}, hue ${p.hue_min}..${p.hue_max}, S >= ${p.sat_min}, V >= ${p.val_min}`);
    const overlay = await page.evaluate(() => window.brittlestar.tuning.overlayCount);
    check('the overlay accepts about the marker\'s area', overlay >= 0.8 * p.area_px && overlay <= 2 * p.area_px,
      `${overlay} px on the frame, marker ${p.area_px} px`);
    console.log(`TUNING_PROPOSAL ${JSON.stringify(p)}`);

    const [bx, by, bw, bh] = BACKGROUND;
    await drag(bx, by, bx + bw - 1, by + bh - 1);
    const err = await until('the refusal of a background box', () => page.evaluate(() => window.brittlestar.tuning.error), 10000);
    const gone = await page.evaluate(() => window.brittlestar.tuning.proposal === null && document.getElementById('tune-toml').textContent === '');
    check('a box over bare floor is refused and shows no proposal', /422/.test(err) && /saturated/.test(err) && gone, err);
  } finally {
    await close();
  }
  check('no console errors or page errors', problems.length === 0, problems.join(' | '));
}

run(main);
