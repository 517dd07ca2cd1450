"""The package's layers: imports point one way, there is no import cycle, and no module
reaches into another module's private names.

Layers, lowest first (a module may import its own subpackage and any lower layer):
errors and the progress bar; numerics; design; output; distributed; lattice; plotting; the
command line and the package itself.
"""

import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "fpd_control"

LAYERS = {
    "fpd_control.errors": 0,
    "fpd_control._progress": 0,
    "fpd_control.numerics": 1,
    "fpd_control.design": 2,
    "fpd_control.output": 3,
    "fpd_control.distributed": 4,
    "fpd_control.lattice": 5,
    "fpd_control.plotting": 6,
    "fpd_control.cli": 7,
    "fpd_control.__main__": 8,
    "fpd_control._compat": 7,
    "fpd_control": 8,
}


def module_name(path):
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def layer(mod):
    """The layer of a module: that of its longest listed prefix."""
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if mod == prefix or mod.startswith(prefix + "."):
            return LAYERS[prefix]
    raise AssertionError(f"{mod} is in no layer: add it to LAYERS")


def group(mod):
    """The subpackage (or top-level module) a module belongs to."""
    parts = mod.split(".")
    return ".".join(parts[:2])


def imports(mod):
    """``(target module, imported names, line)`` of every import of ``fpd_control`` modules in
    ``mod``, lazy (function-level) imports included."""
    path = MODULES[mod]
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("fpd_control"):
                continue
            names = [a.name for a in node.names]
            for name in names:  # "from . import cli" imports a module
                if f"{target}.{name}" in MODULES:
                    out.append((f"{target}.{name}", [], node.lineno))
            rest = [n for n in names if f"{target}.{n}" not in MODULES]
            if rest or not names:
                out.append((target, rest, node.lineno))
        elif isinstance(node, ast.Import):
            out += [
                (a.name, [], node.lineno) for a in node.names if a.name.startswith("fpd_control")
            ]
    return out


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_imports_point_down_the_layers(mod):
    for target, _, line in imports(mod):
        if target == mod or group(target) == group(mod) and target != "fpd_control":
            continue
        assert layer(target) < layer(mod), (
            f"{mod}:{line} imports {target}: layer {layer(mod)} may import only lower layers "
            f"(or its own subpackage), and {target} is layer {layer(target)}"
        )


def test_no_import_cycle():
    graph = {m: {t for t, _, _ in imports(m) if t in MODULES and t != m} for m in MODULES}
    # a subpackage's __init__ is imported with any of its modules: not an edge to follow
    graph = {
        m: {t for t in ts if MODULES[t].name != "__init__.py" or t == "fpd_control"}
        for m, ts in graph.items()
    }
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == "open":
                cycle = stack[stack.index(t) :] + [t]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_no_module_imports_another_modules_private_names(mod):
    for target, names, line in imports(mod):
        private = [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not private, (
            f"{mod}:{line} imports the private {private} of {target}: "
            "promote what is shared to a public helper"
        )


def test_every_module_is_in_a_layer_and_the_subpackages_say_what_they_own():
    for mod, path in MODULES.items():
        layer(mod)
        doc = ast.get_docstring(ast.parse(path.read_text()))
        assert doc and len(doc) > 40, f"{mod} has no module docstring saying what it owns"
        if path.name == "__init__.py" and mod != "fpd_control":
            assert "Layer:" in doc, f"{mod}'s docstring does not say what it may import"


def code_lines(src, node):
    """Lines of code of a function: its lines without blank lines, comments and docstring
    (the docstring's lines by number: subtracting its length from a count without blank
    lines would also subtract the docstring's blank lines, a second time)."""
    first = node.body[0] if node.body else None
    doc = (
        range(first.lineno, first.end_lineno + 1)
        if isinstance(first, ast.Expr)
        and isinstance(first.value, ast.Constant)
        and isinstance(first.value.value, str)
        else range(0)
    )
    return sum(
        1
        for k in range(node.lineno, node.end_lineno + 1)
        if k not in doc and src[k - 1].strip() and not src[k - 1].strip().startswith("#")
    )


def test_code_lines_count_neither_the_docstring_nor_its_blank_lines():
    src = [
        "def f(x):",
        '    """Summary.',
        "",
        "    More.",
        '    """',
        "    # a comment",
        "",
        "    y = x",
        "    return y",
    ]
    assert code_lines(src, ast.parse("\n".join(src)).body[0]) == 3


def test_classes_are_one_job_and_functions_are_steps():
    """No class over 400 lines (docstrings included) and no function over 80 lines of code
    (docstrings, comments and blank lines aside)."""
    long = []
    for mod, path in MODULES.items():
        src = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(src))):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > 400:
                long.append(
                    f"{mod}:{node.lineno} class {node.name}: "
                    f"{node.end_lineno - node.lineno + 1} lines"
                )
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if code_lines(src, node) > 80:
                    long.append(
                        f"{mod}:{node.lineno} {node.name}: {code_lines(src, node)} lines of code"
                    )
    assert not long, "too long: " + "; ".join(long)
