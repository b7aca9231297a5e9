// What the browser scripts (page.test.js, tuning.test.js) share: the check list and
// its summary, polling until a condition holds, and Debian's headless Chromium with a
// fresh profile.
'use strict';

const fs = require('fs');
const os = require('os');
const path = require('path');
const { chromium } = require('playwright-core');

const results = [];
function check(name, ok, detail = '') {
  results.push({ name, ok });
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${name}${detail ? ' — ' + detail : ''}`);
}

async function until(what, fn, timeoutMs, everyMs = 100) {
  const end = Date.now() + timeoutMs;
  let last;
  while (Date.now() < end) {
    try {
      last = await fn();
      if (last) return last;
    } catch (e) {
      last = e;
    }
    await new Promise((r) => setTimeout(r, everyMs));
  }
  throw new Error(`timed out after ${timeoutMs} ms waiting for ${what}${last instanceof Error ? ': ' + last.message : ''}`);
}

// A fresh profile each run (playwright passes it as --user-data-dir); `close()`
// ends the browser and removes the profile.
async function launch(exe) {
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'brittlestar-chromium-'));
  const browser = await chromium.launchPersistentContext(userDataDir, {
    executablePath: exe,
    headless: true,
    viewport: { width: 1440, height: 940 },
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
    ],
  });
  const close = async () => {
    await browser.close();
    fs.rmSync(userDataDir, { recursive: true, force: true });
  };
  return { browser, close };
}

// Runs `main`, records a throw as a failed check, prints the summary and exits 0
// only when every check passed.
function run(main) {
  main()
    .catch((e) => check('browser test ran to the end', false, e.stack || String(e)))
    .finally(() => {
      const failed = results.filter((r) => !r.ok).length;
      console.log(`${results.length - failed} passed, ${failed} failed`);
      process.exit(failed ? 1 : 0);
    });
}

module.exports = { check, until, launch, run };
