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
    """Lines of code of a function: its lines without blank lines, comments and docstring."""
    lines = [
        line
        for line in src[node.lineno - 1 : node.end_lineno]
        if line.strip() and not line.strip().startswith("#")
    ]
    first = node.body[0] if node.body else None
    doc = (
        first.end_lineno - first.lineno + 1
        if isinstance(first, ast.Expr)
        and isinstance(first.value, ast.Constant)
        and isinstance(first.value.value, str)
        else 0
    )
    return len(lines) - doc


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
