"""Local Sphinx extension of the fpd_control documentation.

At ``config-inited`` it writes generated sources, so that the site follows the code without
hand-kept lists:

- ``api_sections.rst`` (included by ``api.rst``): one section per layer of the package
  (``numerics``, ``design``, ``output``, ``distributed``, ``lattice``, ``plotting``, ``cli``,
  ``errors``), in it one autosummary per defining module of the names in
  ``fpd_control.__all__`` (new public names appear on their own) and of the modules used by
  name (plotting, command line, Riccati, stability, networks);
- ``_generated/cli_*.txt``: the ``--help`` text of the command line;
- ``_generated/figures/``: Fig. 1, its printed table and a lattice run, made by the command
  line while the site is built.

It also provides ``reset_argv`` for sphinx-gallery: every example runs with ``--out`` pointing
into the build tree (a relative path: the site shows no folder of the build machine), as the
test suite runs it with ``--out DIR``; and the ``bench-table`` directive, which renders a
benchmark's CSV file as a table.
"""

import csv
import importlib
import inspect
import os
import re

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

#: Modules whose public names are used as ``fpd_control.<module>.<name>``.
EXTRA_MODULES = (
    "fpd_control.plotting",
    "fpd_control.cli",
    "fpd_control.numerics.riccati",
    "fpd_control.numerics.stability",
    "fpd_control.lattice.networks",
)

#: The package's layers, lowest first: the API reference has one section per layer.
LAYERS = (
    "fpd_control.numerics",
    "fpd_control.design",
    "fpd_control.output",
    "fpd_control.distributed",
    "fpd_control.lattice",
    "fpd_control.plotting",
    "fpd_control.cli",
    "fpd_control.errors",
)


def _summary(module):
    doc = inspect.getdoc(module) or module.__name__
    return doc.strip().split("\n\n")[0].replace("\n", " ").rstrip(".")


def _layer_of(module):
    return next(layer for layer in LAYERS if module == layer or module.startswith(layer + "."))


def _section(title, text, names, rule="~"):
    lines = [
        title,
        rule * len(title),
        "",
        text,
        "",
        ".. autosummary::",
        "   :toctree: generated/",
        "   :nosignatures:",
        "",
    ]
    lines += [f"   {name}" for name in names]
    return lines + [""]


def _public_names():
    """``{defining module: [qualified names]}``: ``fpd_control.__all__`` by defining module,
    then the public names of :data:`EXTRA_MODULES` not already listed."""
    import fpd_control

    groups, listed = {}, set()
    for name in fpd_control.__all__:
        obj = getattr(fpd_control, name)
        module = getattr(obj, "__module__", "fpd_control") or "fpd_control"
        groups.setdefault(module, []).append(f"fpd_control.{name}")
        listed.add(id(obj))
    for module in EXTRA_MODULES:
        mod = importlib.import_module(module)
        names = [n for n in getattr(mod, "__all__", []) if id(getattr(mod, n)) not in listed]
        if names:
            groups.setdefault(module, []).extend(f"{module}.{n}" for n in names)
    return groups


def api_sections():
    """reST of the API reference: one section per layer (its subpackage's summary and the
    layers it may import), in it one subsection per defining module of the public names."""
    groups = _public_names()
    lines = []
    for layer in LAYERS:
        modules = sorted(m for m in groups if _layer_of(m) == layer)
        if not modules:
            continue
        title = f"``{layer}``"
        mod = importlib.import_module(layer)
        lines += [title, "-" * len(title), "", _summary(mod) + ".", ""]
        layer_rule = [
            p for p in (inspect.getdoc(mod) or "").split("\n\n") if p.startswith("Layer:")
        ]
        lines += [" ".join(layer_rule[0].split()), ""] if layer_rule else []
        for module in modules:
            names = groups[module]
            text = _summary(importlib.import_module(module)) + "."
            if module == layer:
                lines += [".. autosummary::", "   :toctree: generated/", "   :nosignatures:", ""]
                lines += [f"   {name}" for name in names] + [""]
            else:
                lines += _section(f"``{module}``", text, names)
    return "\n".join(lines)


def _write(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    old = open(path, encoding="utf-8").read() if os.path.exists(path) else None
    if old != text:  # unchanged files keep their time stamps
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)


def _command_figures(out):
    """Fig. 1 and a lattice run, drawn by the command line itself, and the printed table."""
    import io

    from fpd_control import cli

    os.makedirs(out, exist_ok=True)
    text = io.StringIO()
    cli.run_paper(out=out, dpi=110, stream=text)
    # the sample output: what the command prints, with the folder as the user would type it
    _write(os.path.join(out, "paper_output.txt"), text.getvalue().replace(out, "figures"))
    text = io.StringIO()
    summary = cli.run_lattice(200, out=out, dpi=110, progress=False, stream=text)
    printed = [line for line in text.getvalue().splitlines() if not line.startswith("wrote")]
    _write(os.path.join(out, "lattice_output.txt"), "\n".join(printed) + "\n")
    for path in summary["files"]:
        kind = path.rsplit("_", 1)[1]  # spacetime.png, convergence.png
        os.replace(path, os.path.join(out, f"lattice_{kind}"))


def generate(app, config=None):
    from fpd_control.cli import build_parser

    out = os.path.join(app.srcdir, "_generated")
    # beside api.rst, so that autosummary's stub pages land in generated/ for both
    _write(os.path.join(app.srcdir, "api_sections.rst"), api_sections())
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    os.environ.setdefault("COLUMNS", "92")
    _write(os.path.join(out, "cli_main.txt"), parser.format_help())
    for name, p in sub.choices.items():
        _write(os.path.join(out, f"cli_{name}.txt"), p.format_help())
    _command_figures(os.path.join(out, "figures"))


def reset_argv(gallery_conf, script_vars):
    """Arguments of every gallery example: ``--out`` inside the build tree, relative to the
    folder the example runs in (sphinx-gallery runs it in ``examples/``), so that what it
    prints (``wrote ../docs/auto_examples/_out/...``) names no folder of the build machine."""
    out = os.path.join(gallery_conf["src_dir"], "auto_examples", "_out")
    os.makedirs(out, exist_ok=True)
    here = os.path.dirname(os.path.abspath(script_vars["src_file"]))
    return ["--out", os.path.relpath(out, here)]


#: A cell that reads as a number (right-aligned): ``1.00581``, ``<=0.6460``, ``1.5e+05``,
#: ``12 %``, ``1.00651 (5 it)``, or a dash for none
_NUMBER = re.compile(
    r"^(<=|>=|<|>|~)?\s*[-+]?(\d[\d,]*\.?\d*|\.\d+)([eE][-+]?\d+)?\s*(%|x|\(\s*\d+ it\))?$"
    r"|^[-—]$"
)


class BenchTable(SphinxDirective):
    """``.. bench-table:: _static/NAME.csv``: a benchmark's CSV file as a table.

    The file's first row that is not a comment is the header; lines starting with ``#`` are
    reST shown under the table (say there which command printed the numbers, when and on
    which machine). Cells that are numbers are right-aligned. Option ``:caption:`` (reST)
    titles the table. A benchmark script writes such a file with the ``csv`` module::

        print("# python benchmarks/NAME.py, 2-core machine", file=fh)
        csv.writer(fh).writerows([header, *rows])
    """

    required_arguments = 1
    has_content = False
    option_spec = {"caption": directives.unchanged}

    def run(self):
        rel, path = self.env.relfn2path(self.arguments[0])
        self.env.note_dependency(rel)
        try:
            with open(path, encoding="utf-8", newline="") as fh:
                lines = fh.read().splitlines()
        except OSError as exc:
            raise self.error(f"bench-table: cannot read {self.arguments[0]}: {exc}") from exc
        notes = [line[1:].strip() for line in lines if line.startswith("#")]
        rows = list(csv.reader(line for line in lines if line.strip() and line[0] != "#"))
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            raise self.error(
                f"bench-table: {self.arguments[0]} needs a header row and rows of as many "
                f"cells ({[len(r) for r in rows]})"
            )
        table = nodes.table(classes=["bench-table"])
        if "caption" in self.options:
            text, messages = self.state.inline_text(self.options["caption"], self.lineno)
            table += nodes.title(self.options["caption"], "", *text, *messages)
        group = nodes.tgroup(cols=len(rows[0]))
        table += group
        group += [nodes.colspec(colwidth=1) for _ in rows[0]]
        group += nodes.thead("", self._row(rows[0]))
        group += nodes.tbody("", *(self._row(r) for r in rows[1:]))
        out = [table]
        if notes:
            note = nodes.container(classes=["bench-table-note"])
            self.state.nested_parse(StringList(notes, rel), self.content_offset, note)
            out.append(note)
        return out

    @staticmethod
    def _row(cells):
        row = nodes.row()
        for cell in cells:
            number = bool(_NUMBER.match(cell.strip()))
            row += nodes.entry(
                "", nodes.paragraph(text=cell.strip()), classes=["bench-number"] if number else []
            )
        return row


def break_dotted_title(app, pagename, templatename, context, doctree):
    """Let the title of an API page (``fpd_control.lattice.networks.coupled_map_network``)
    wrap after its dots rather than inside a name: a ``<wbr>`` after every dot of its h1."""
    body = context.get("body", "")
    if not pagename.startswith("generated/") or "<h1>" not in body:
        return
    start = body.index("<h1>")
    end = body.index("</h1>", start)  # the text, then the headerlink (no dot in either tag)
    context["body"] = body[:start] + body[start:end].replace(".", ".<wbr>") + body[end:]


def setup(app):
    app.add_directive("bench-table", BenchTable)
    app.connect("html-page-context", break_dotted_title)
    # before autosummary reads its sources (autosummary_generate lists the generated file)
    app.connect("config-inited", generate, priority=100)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
