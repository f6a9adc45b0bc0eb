// Load a page in headless Chromium (playwright-core from .tools/) and print what it shows, as JSON:
//   node scripts/browser_page.mjs URL [--wait-status] [--shot FILE.png] [--eval JS]
// --wait-status: wait until #status holds something other than "loading..."; --eval: run JS in the
// page after that (e.g. move a slider) and wait for two frames; --shot: a PNG of the viewport.
// Prints {status, flags, errors (console errors and page errors), eval}.  Used by tests/test_view.py.
import { createRequire } from 'module';
import path from 'path';
import { fileURLToPath } from 'url';

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, '..', '.tools', 'package.json'));
const { chromium } = require('playwright-core');
const args = process.argv.slice(2);
const url = args[0];
const opt = (name) => { const i = args.indexOf(name); return i >= 0 ? args[i + 1] : null; };
const browser = await chromium.launch({
  executablePath: process.env.CDRF_BAKE_CHROMIUM || '/usr/bin/chromium',
  args: ['--headless=new', '--no-sandbox', '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
    '--disable-dev-shm-usage'],
});
const out = { errors: [] };
try {
  const page = await browser.newPage({ viewport: { width: 640, height: 480 } });
  page.on('console', (m) => { if (m.type() === 'error') out.errors.push(m.text()); });
  page.on('pageerror', (e) => out.errors.push(String(e)));
  await page.goto(url);
  if (args.includes('--wait-status')) {
    await page.waitForFunction(() => { const s = document.getElementById('status');
      return s && !s.textContent.startsWith('loading'); }, null, { timeout: 60000 });
  }
  const frames = () => page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
  await frames();
  if (opt('--shot-before')) await page.screenshot({ path: opt('--shot-before') });
  if (opt('--eval')) { out.eval = await page.evaluate(opt('--eval')); await frames(); }
  out.status = await page.evaluate(() => document.getElementById('status')?.textContent ?? null);
  out.flags = await page.evaluate(() => document.getElementById('flags')?.textContent ?? null);
  if (opt('--shot')) await page.screenshot({ path: opt('--shot') });
} finally {
  await browser.close();
}
console.log(JSON.stringify(out));
