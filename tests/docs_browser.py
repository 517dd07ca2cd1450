"""Read the built documentation site in headless Chromium and measure what overflows.

Used by ``tests/test_docs.py`` (the ``docs`` stage of CI) and runnable on its own, to list
every page with its widest element and to take screenshots::

    python tests/docs_browser.py docs/_build/html [--shots DIR] [--widths 1280,800]

Every page is loaded once from a local HTTP server (``127.0.0.1``, a free port), MathJax is
awaited, and the layout is measured at each width by resizing the viewport (Chrome DevTools'
``Emulation.setDeviceMetricsOverride``), without reloading. An element is *cut off* when

- its content is wider than its box (``scrollWidth > clientWidth``) and neither it nor an
  ancestor scrolls horizontally (``overflow-x: auto`` or ``scroll``): the content is clipped
  (``overflow-x: hidden``) or spills over its neighbours;
- it reaches beyond the viewport, or beyond the article's column, with no horizontally
  scrolling ancestor;
- the page itself scrolls sideways (``documentElement.scrollWidth > clientWidth``).

A block that scrolls inside its own box (a wide table, a long output) is not cut off; it is
reported as the page's widest element.
"""

import argparse
import contextlib
import functools
import http.server
import json
import pathlib
import shutil
import socketserver
import tempfile
import threading

#: Chromium's switches: headless, no sandbox (CI runs as root), and nothing that phones home
#: (a closed network refuses those connections and the browser then stalls).
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
)
WIDTHS = (1280, 800)
HEIGHT = 900
#: px of slack for sub-pixel rounding
SLACK = 1

#: JavaScript: the cut-off elements and the widest element of the page as laid out now.
MEASURE = r"""
// MathJax's assistive MathML (for screen readers) is clipped to 1 px but counts in
// scrollWidth: leave it out of the layout while measuring
if (!document.getElementById("fpd-measure")) {
  const style = document.createElement("style");
  style.id = "fpd-measure";
  style.textContent = "mjx-assistive-mml { display: none !important; }";
  document.head.appendChild(style);
}
const SLACK = arguments[0];
// what a reader sees as one block: the candidates for the page's widest element
const WIDEST = "pre, table, mjx-container, img, dt, h1, h2, h3, p, li, dd, figure, svg";
const vw = document.documentElement.clientWidth;
const article = document.querySelector("article.bd-article") || document.body;
const col = article.getBoundingClientRect();
const overflowX = (el) => getComputedStyle(el).overflowX;
const scrolls = (el) => ["auto", "scroll"].includes(overflowX(el));
// the nearest ancestor below `stop` whose overflow-x is not visible (and, with `scrolling`,
// that scrolls: auto or scroll)
const boxOf = (el, stop, scrolling) => {
  for (let a = el.parentElement; a && a !== stop; a = a.parentElement) {
    if (scrolling ? scrolls(a) : overflowX(a) !== "visible") return a;
  }
  return null;
};
const name = (el) => {
  let s = el.tagName.toLowerCase();
  if (el.id) s += "#" + el.id;
  const cls = (typeof el.className === "string" ? el.className : "").trim().split(/\s+/);
  if (cls[0]) s += "." + cls.slice(0, 2).join(".");
  const text = (el.textContent || "").replace(/\s+/g, " ").trim().slice(0, 50);
  return text ? s + " \"" + text + "\"" : s;
};
const problems = [];
const push = (kind, el, detail) => {
  if (problems.length < 40) problems.push({kind: kind, element: name(el), detail: detail});
};
const pageWidth = document.documentElement.scrollWidth;
if (pageWidth > vw + SLACK) push("page scrolls sideways", document.documentElement,
  "page " + pageWidth + " px, viewport " + vw + " px");
let widest = null;
for (const el of document.body.querySelectorAll("*")) {
  const st = getComputedStyle(el);
  if (st.display === "none" || st.visibility === "hidden") continue;
  const r = el.getBoundingClientRect();
  if (r.width === 0 || r.height === 0) continue;
  if (el.tagName.startsWith("MJX-") && el.tagName !== "MJX-CONTAINER") continue;  // MathJax's
  const content = el.scrollWidth;
  const wider = el.clientWidth > 0 && content > el.clientWidth + SLACK;
  const inArticle = article !== document.body && article.contains(el) && el !== article;
  if (boxOf(el, document.documentElement, false) === null
      && (r.right > vw + SLACK || r.left < -SLACK)) {
    push("beyond the viewport", el,
      Math.round(r.left) + ".." + Math.round(r.right) + " px of " + vw);
  }
  if (!inArticle) {  // the theme's header and sidebars: nothing clipped, nothing sideways
    if (wider && st.overflowX !== "visible" && el !== document.documentElement
        && el !== document.body && !el.contains(article)) {
      push("content cut off", el, "content " + content + " px in a box of "
        + el.clientWidth + " px (overflow-x: " + st.overflowX + ")");
    }
    continue;
  }
  const box = boxOf(el, article, true);  // a block that scrolls inside the article
  if (box === null && (r.right > col.right + SLACK || r.left < col.left - SLACK)) {
    push("beyond the column", el, Math.round(r.left) + ".." + Math.round(r.right)
      + " px, column " + Math.round(col.left) + ".." + Math.round(col.right));
  }
  if (wider && box === null) {
    if (el.tagName === "MJX-CONTAINER" && st.display === "block") {
      push("equation scrolls", el, "content " + content + " px in a box of "
        + el.clientWidth + " px");
    } else if (!scrolls(el) && st.display !== "inline") {
      push(st.overflowX === "visible" ? "content spills" : "content cut off", el,
        "content " + content + " px in a box of " + el.clientWidth + " px");
    }
  }
  if (el.matches(WIDEST) && (widest === null || content > widest.content)) {
    const scroller = scrolls(el) ? el : box;
    widest = {element: name(el), content: content, box: Math.round(r.width),
              scrolls: scroller !== null && scroller.scrollWidth > scroller.clientWidth + SLACK};
  }
}
return {viewport: vw, column: Math.round(col.width), problems: problems, widest: widest};
"""

#: JavaScript (async): wait for MathJax's typesetting and the images.
SETTLE = r"""
const done = arguments[arguments.length - 1];
const images = Array.from(document.images).map((img) => img.complete ? null :
  new Promise((ok) => { img.onload = img.onerror = ok; }));
const maths = (window.MathJax && MathJax.startup && MathJax.startup.promise)
  ? MathJax.startup.promise : Promise.resolve();
Promise.all([maths, document.fonts.ready, ...images.filter(Boolean)])
  .then(() => done(true), () => done(false));
"""


def find_chromium():
    """Paths of the Chromium binary and its driver, or ``None`` for each one missing."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    return browser, shutil.which("chromedriver")


def pages(site):
    """The HTML pages of the built ``site``, relative to it, sorted (not the theme's
    fragments in ``_static/`` nor the sources in ``_sources/``)."""
    site = pathlib.Path(site)
    found = (p.relative_to(site) for p in site.rglob("*.html"))
    return sorted(str(p) for p in found if p.parts[0] not in ("_static", "_sources", "_images"))


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    """Files of the site, cacheable (the theme's scripts and MathJax load once), unlogged."""

    def end_headers(self):
        self.send_header("Cache-Control", "max-age=3600")
        super().end_headers()

    def log_message(self, *args):  # no request log on stderr
        pass


@contextlib.contextmanager
def serve(site):
    """An HTTP server of ``site`` on 127.0.0.1 (a free port) for as long as the block runs;
    yields its base URL."""
    handler = functools.partial(_QuietHandler, directory=str(site))
    with socketserver.ThreadingTCPServer(("127.0.0.1", 0), handler) as httpd:
        thread = threading.Thread(target=httpd.serve_forever, daemon=True)
        thread.start()
        try:
            yield f"http://127.0.0.1:{httpd.server_address[1]}/"
        finally:
            httpd.shutdown()


@contextlib.contextmanager
def chromium(browser, driver):
    """A headless Chromium under Selenium with a fresh profile, closed at the end."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="fpd-docs-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    options.page_load_strategy = "eager"  # then SETTLE waits for MathJax, fonts and images
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.add_argument(f"--window-size={WIDTHS[0]},{HEIGHT}")
    web = webdriver.Chrome(options=options, service=Service(executable_path=driver))
    try:
        web.set_page_load_timeout(60)
        web.set_script_timeout(60)
        yield web
    finally:
        web.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _viewport(web, width):
    web.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride",
        {"width": width, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
    )


def measure(site, widths=WIDTHS, shots=None, only=None):
    """Measure every page of the built ``site`` at every width.

    Returns ``{page: {width: {"viewport", "column", "problems", "widest"}}}``; ``shots``: a
    folder for a full-page screenshot per page and width (``page-name_1280.png``); ``only``:
    pages to measure (default all).
    """
    browser, driver = find_chromium()
    if browser is None or driver is None:
        raise RuntimeError(
            "Chromium and chromedriver are needed (apt-get install chromium chromium-driver)"
        )
    results = {}
    with serve(site) as base, chromium(browser, driver) as web:
        for page in only or pages(site):
            _viewport(web, widths[0])
            web.get(base + page)
            web.execute_async_script(SETTLE)
            results[page] = {}
            for width in widths:
                _viewport(web, width)
                results[page][width] = web.execute_script(MEASURE, SLACK)
                if shots is not None:
                    _screenshot(web, pathlib.Path(shots), page, width)
    return results


def _screenshot(web, folder, page, width):
    """A screenshot of the whole page (the viewport stretched to the page's height)."""
    folder.mkdir(parents=True, exist_ok=True)
    height = web.execute_script("return document.documentElement.scrollHeight")
    web.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride",
        {
            "width": width,
            "height": min(int(height), 12000),
            "deviceScaleFactor": 1,
            "mobile": False,
        },
    )
    name = page.replace("/", "__").removesuffix(".html")
    web.save_screenshot(str(folder / f"{name}_{width}.png"))
    _viewport(web, width)


def describe_widest(w):
    """The widest element as one phrase: what it is, how wide its content is, whether it
    scrolls inside its own box."""
    if w is None:
        return "-"
    return f"{w['element']}: {w['content']} px" + (" (scrolls in its box)" if w["scrolls"] else "")


def report(results):
    """One line per page and width: the widest element, and each cut-off element."""
    lines = []
    for page, by_width in results.items():
        for width, r in by_width.items():
            widest = describe_widest(r["widest"])
            lines.append(f"{page} @{width} (column {r['column']} px): widest {widest}")
            lines += [f"    {p['kind']}: {p['element']} ({p['detail']})" for p in r["problems"]]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("site", help="the built HTML site, e.g. docs/_build/html")
    parser.add_argument("--shots", help="folder for screenshots")
    parser.add_argument("--widths", default=",".join(map(str, WIDTHS)))
    parser.add_argument("--json", help="write the measurements to this file")
    parser.add_argument("pages", nargs="*", help="pages to measure (default: all)")
    args = parser.parse_intermixed_args(argv)
    widths = tuple(int(w) for w in args.widths.split(","))
    results = measure(args.site, widths, args.shots, args.pages or None)
    print(report(results))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=1))
    bad = sum(len(r["problems"]) for by in results.values() for r in by.values())
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
