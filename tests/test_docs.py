"""The documentation: it builds with Sphinx with warnings as errors, documents every public
name, shows every example of the gallery, and points nowhere outside the repository; the
built site shows no path of the build machine and no raw Markdown table, has no empty
sidebar, and nothing on any page is cut off at 1280 px in headless Chromium
(``tests/docs_browser.py``). One build serves all the tests of the docs stage."""

import csv
import importlib.util
import os
import pathlib
import re
import subprocess
import sys

import docs_browser
import pytest

import fpd_control

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
README = (ROOT / "README.md").read_text()

DOCS_MODULES = ("sphinx", "numpydoc", "sphinx_gallery", "pydata_sphinx_theme", "selenium")


def require_docs_extra():
    missing = [m for m in DOCS_MODULES if importlib.util.find_spec(m) is None]
    if missing:
        pytest.fail(
            f"the docs extra is not installed (missing {', '.join(missing)}): run "
            'python -m pip install -e ".[test,docs]", the README\'s test command'
        )


@pytest.fixture(scope="module")
def html(tmp_path_factory):
    """Build the site once, as CI does: sphinx-build -W (warnings are errors)."""
    require_docs_extra()
    out = tmp_path_factory.mktemp("html")
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-b",
            "html",
            "-q",
            str(DOCS),
            str(out),
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=900,
    )
    assert proc.returncode == 0, f"sphinx-build -W failed:\n{proc.stdout}\n{proc.stderr}"
    return out


@pytest.mark.slow
@pytest.mark.docs
def test_docs_build_with_warnings_as_errors(html):
    assert (html / "index.html").is_file()
    for page in (
        "getting_started",
        "from_dlqr",
        "mathematics",
        "distributed",
        "dask",
        "command_line",
        "benchmarks",
        "api",
        "changelog",
    ):
        assert (html / f"{page}.html").is_file(), page


@pytest.mark.slow
@pytest.mark.docs
def test_every_public_name_has_an_api_page(html):
    api = (html / "api.html").read_text()
    for name in fpd_control.__all__:
        page = html / "generated" / f"fpd_control.{name}.html"
        assert page.is_file(), f"no API page for fpd_control.{name}"
        assert f"generated/fpd_control.{name}.html" in api
    text = (html / "generated" / "fpd_control.fpd_design.html").read_text()
    assert "Parameters" in text and "Returns" in text and "Examples" in text  # numpydoc


@pytest.mark.slow
@pytest.mark.docs
def test_gallery_shows_every_example_with_figures_and_output(html):
    for script in EXAMPLES:
        page = html / "auto_examples" / f"{script.stem}.html"
        assert page.is_file(), f"{script.name} is not in the gallery"
        text = page.read_text()
        assert re.search(r'<img[^>]+src="[^"]*sphx_glr_' + script.stem, text), (
            f"{script.name}: no figure on its gallery page"
        )
        assert "sphx-glr-script-out" in text, f"{script.name}: no printed output"
        # progress bars draw frames on a terminal only: no carriage-return frames here
        assert "\r" not in text and "&#13;" not in text, f"{script.name}: progress frames"


@pytest.mark.slow
@pytest.mark.docs
def test_maths_is_typeset_offline(html):
    text = (html / "mathematics.html").read_text()
    assert r"\Gamma^*" in text and 'class="math' in text
    # MathJax is served from the site itself: no request leaves the machine
    (script,) = re.findall(r'<script[^>]+src="([^"]*mathjax[^"]*)"', text)
    assert not script.startswith(("http:", "https:", "//")), script
    assert (html / "_static" / "mathjax" / "tex-chtml.js").is_file()


@pytest.mark.slow
@pytest.mark.docs
def test_command_line_page_shows_fig1_and_the_table(html):
    text = (html / "command_line.html").read_text()
    assert "fig1.png" in text and "lattice_spacetime.png" in text
    assert "global FPD, distributed" in text and "KL, Gamma as cov." in text
    assert (html / "_images" / "fig1.png").is_file()


#: Text files of the built site (the pickled .doctrees are the build's cache, not the site).
SITE_TEXT = (".html", ".txt", ".js", ".css", ".json", ".csv", ".py", ".ipynb", ".svg", ".inv")
#: Folders that only a build machine has.
MACHINE_FOLDERS = ("/work/", "/root/", "/tmp/", "/home/", "/Users/", "C:\\")
#: A Markdown table's rule line: |---|---| (with optional colons and spaces)
MARKDOWN_RULE = re.compile(r"^\s*\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)+\|?\s*$", re.M)


def site_files(html):
    return [p for p in html.rglob("*") if p.suffix in SITE_TEXT and ".doctrees" not in p.parts]


@pytest.mark.slow
@pytest.mark.docs
def test_no_page_shows_a_path_of_the_build_machine(html):
    here = (str(ROOT), str(ROOT.resolve()), str(html))  # nowhere, not even in vendored files
    found = {}
    for path in site_files(html):
        rel = path.relative_to(html)
        # the theme's and MathJax's own files (_static/<folder>/) quote folders of theirs
        vendored = rel.parts[0] == "_static" and len(rel.parts) > 2
        text = path.read_text(errors="replace")
        hits = sorted({f for f in here + (() if vendored else MACHINE_FOLDERS) if f in text})
        if hits:
            found[str(rel)] = hits
    assert not found, f"absolute paths in the built site: {found}"


@pytest.mark.slow
@pytest.mark.docs
def test_no_page_shows_a_raw_markdown_table(html):
    raw = []
    for page in html.rglob("*.html"):
        for block in re.findall(r"<pre[^>]*>(.*?)</pre>", page.read_text(), flags=re.S):
            if MARKDOWN_RULE.search(re.sub(r"<[^>]+>", "", block)):
                raw.append(str(page.relative_to(html)))
    assert not raw, f"Markdown tables shown as text (use bench-table or list-table): {raw}"
    bench = (html / "benchmarks.html").read_text()
    assert bench.count('<table class="bench-table') >= 8  # every benchmark table is a table
    maths = (html / "mathematics.html").read_text()
    for threshold in ("0.3", "0.2", "0.15"):  # the capture rates name their threshold
        assert f"captured, threshold {threshold}</p></th>" in maths, threshold


@pytest.mark.slow
@pytest.mark.docs
def test_no_page_has_an_empty_sidebar(html):
    empty = re.compile(
        r'aria-label="Section Navigation">\s*<p class="bd-links__title"[^>]*>'
        r'Section Navigation</p>\s*<div class="bd-toc-item navbar-nav">\s*</div>'
    )
    pages = [str(p.relative_to(html)) for p in html.rglob("*.html") if empty.search(p.read_text())]
    assert not pages, f"an empty 'Section Navigation' sidebar on {pages}"
    assert 'aria-label="Section Navigation"' in (html / "api.html").read_text()  # the API's stays


@pytest.mark.slow
@pytest.mark.docs
def test_nothing_is_cut_off_at_1280_px_in_chromium(html):
    browser, driver = docs_browser.find_chromium()
    if browser is None or driver is None:
        pytest.skip(
            "chromium and chromedriver are not installed and could not be (.ci/run installs "
            "them with apt-get install chromium chromium-driver): the pages were not measured"
        )
    results = docs_browser.measure(html, widths=(1280,))
    assert len(results) >= len(EXAMPLES) + 10  # every page was read
    bad = {page: r for page, r in results.items() if r[1280]["problems"]}
    assert not bad, "cut off at 1280 px:\n" + docs_browser.report(bad)


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_examples_have_a_gallery_title(script):
    """sphinx-gallery needs a module docstring that starts with a title and its underline."""
    text = script.read_text()
    match = re.match(r'"""\n(?P<title>[^\n]+)\n(?P<rule>=+)\n', text)
    assert match, f"{script.name}: the docstring must start with a title line and ==== below"
    assert len(match["rule"]) >= len(match["title"]), script.name


def test_the_pages_state_the_budgets_and_thresholds_the_code_has():
    """The sentences on timeouts, the verdict's budget and the capture threshold quote the
    code's own defaults and constants."""
    import inspect

    from fpd_control.cli.lattice import CAPTURE_TOL
    from fpd_control.distributed import certificate

    fit = inspect.signature(fpd_control.DistributedFPD.fit).parameters
    certify = inspect.signature(fpd_control.DistributedFPD.certify).parameters
    captured = inspect.signature(fpd_control.LatticeSimulation.captured).parameters
    distributed = (DOCS / "distributed.rst").read_text()
    glossary = (DOCS / "glossary.rst").read_text()
    assert "bounds the whole fit" not in distributed
    assert f"``timeout={fit['timeout'].default:g}`` bounds one thing" in distributed
    assert f"``max_iter`` (default {fit['max_iter'].default})" in distributed
    budget = f"max(seconds of the rounds, {certificate.MIN_VERDICT_SECONDS:g} s)"
    dense = f"dense eigenvalues up to {certificate.DENSE_VERDICT_MAX_N} nodes"
    for page in (distributed, glossary):
        assert budget in page and f"certify(timeout={certify['timeout'].default:g})" in page
    assert dense in distributed and f"above {certificate.DENSE_VERDICT_MAX_N} nodes" in glossary
    # the capture threshold: one default for captured() and the command line, named where
    # capture rates are quoted
    assert captured["tol"].default == CAPTURE_TOL
    maths = (DOCS / "mathematics.rst").read_text()
    assert f"whose default threshold {CAPTURE_TOL:g} is also the one" in maths
    assert ".. bench-table:: _static/capture_fraction.csv" in maths
    rows = (DOCS / "_static" / "capture_fraction.csv").read_text().splitlines()
    header = next(csv.reader(r for r in rows if not r.startswith("#")))
    assert header[-3:] == [f"captured, threshold {t}" for t in ("0.3", "0.2", "0.15")]


@pytest.mark.slow
@pytest.mark.docs
def test_every_benchmark_csv_is_a_table_on_a_page():  # docs: imports Sphinx
    """Each CSV file of docs/_static has a header and rows of as many cells, and a page shows
    it with the bench-table directive (whose number cells are right-aligned)."""
    sys.path.insert(0, str(DOCS / "_ext"))
    try:
        import fpd_docs
    finally:
        sys.path.remove(str(DOCS / "_ext"))
    for cell in ("1.00581", "<=0.6460", "1.5096e+05", "12 %", "1.00651 (5 it)", "-", "—"):
        assert fpd_docs._NUMBER.match(cell), cell
    for cell in ("ring", "scale-free *", "a=3.9, blocks of 2", "True", "0.1, 0.2"):
        assert not fpd_docs._NUMBER.match(cell), cell
    pages = "".join(p.read_text() for p in DOCS.glob("*.rst"))
    tables = sorted((DOCS / "_static").glob("*.csv"))
    assert tables
    for path in tables:
        lines = [r for r in path.read_text().splitlines() if r.strip() and r[0] != "#"]
        rows = list(csv.reader(lines))
        assert len(rows) >= 2 and {len(r) for r in rows} == {len(rows[0])}, path.name
        assert f".. bench-table:: _static/{path.name}" in pages, f"{path.name} is on no page"


def test_getting_started_has_the_readme_commands():
    bash = [b.strip() for b in re.findall(r"```bash\n(.*?)```", README, flags=re.S)][:2]
    page = (DOCS / "getting_started.rst").read_text()
    for command in bash:
        assert f"   {command}\n" in page, command


def test_nothing_points_outside_the_repository():
    texts = {"README.md": README}
    generated = {"api_sections.rst", "sg_execution_times.rst"}  # written by the build
    sources = [p for p in DOCS.glob("*.rst") if p.name not in generated]
    for path in (
        sources
        + list((ROOT / "fpd_control").glob("*.py"))
        + EXAMPLES
        + list((ROOT / "benchmarks").glob("*.py"))
    ):
        texts[str(path.relative_to(ROOT))] = path.read_text()
    for name, text in texts.items():
        assert "math.md" not in text and "shared/" not in text, name
        assert "../" not in re.sub(r"literalinclude:: \.\./CHANGELOG\.md", "", text), name
    assert not re.findall(r"\]\((?:https?:|\.\./)", README)  # links stay in the repo
