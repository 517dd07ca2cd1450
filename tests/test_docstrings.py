"""Every public docstring passes numpydoc's validation (the lint stage of CI).

The public API is every name in ``__all__`` of ``fpd_control`` and of its subpackages
(``design``, ``distributed``, ``output``, ``lattice``, ``numerics``, ``lattice.networks``,
``plotting``, ``cli``), and the public methods and properties of those classes (defined in
this package, not inherited from python-control). Numeric constants (``RESIDUAL_TOL``, ...)
have no docstring of their own and are documented where they are defined.

The checks (numpydoc's codes, :data:`numpydoc.validate.ERROR_MSGS`), and why these:

- GL06, GL07, GL08, GL09, GL10: a docstring exists, its sections are numpydoc's and in
  numpydoc's order, directives are well-formed: otherwise the API page renders wrongly.
- SS01-SS04, SS06: a one-line summary, capitalised, ending with a period (the API tables
  show it alone).
- PR01-PR10: the Parameters section agrees with the signature (every parameter, no unknown
  one, in order) and gives each a type and a description.
- RT01, RT03-RT05, YD01: a function that returns (yields) something says what.
- SA02-SA04: a See Also section, where there is one, is well-formed.
- EX01: public functions and classes have an Examples section (the doctests of the suite).
  Not required of methods, properties, exceptions, and records: dataclasses and named tuples
  that a function returns, whose example is that function's.

Not checked, on purpose: GL01-GL03, GL05 (blank lines and the place of the closing quotes:
layout, not content); ES01 (an extended summary: a property or a small function needs none);
SA01 (a See Also section: optional in numpydoc's standard); RT02 (a single return value may be
named, as numpy and scipy name theirs); SS05 (numpydoc's test for an imperative summary is "the
first word ends in s": it flags the noun phrases this package and python-control use, such as
"Solutions of ...", only when the noun is plural).

Where numpydoc's ``validate`` is wrong for this package, the check corrects it:

- properties defined by ``property(lambda ...)`` crash its search for the ``def`` line; a
  property's summary may lead with its type (``float: ...``), whose case is not a sentence's;
- a catch-all ``*args``/``**kwargs`` counts as documented when the docstring documents the
  parameters it stands for (python-control's call forms ``sys`` or ``A, B``); such names are
  not "unknown" when the signature has a catch-all;
- records document their fields under Attributes, which then count as the constructor's
  parameters; a class may document its constructor in ``__init__``'s docstring instead of its
  own; the constructor parameters of exceptions are not checked (the package raises them,
  users catch them and read their documented attributes);
- class and static methods are checked as the functions they are (numpydoc sees a bound
  method and skips the Returns checks).
"""

import dataclasses
import functools
import importlib
import inspect
import pathlib
import re
import typing

import numpydoc.validate
import pytest
from numpydoc.docscrape import get_doc_object

pytestmark = pytest.mark.lint

ROOT = pathlib.Path(__file__).resolve().parents[1]

PACKAGES = (
    "fpd_control",
    "fpd_control.design",
    "fpd_control.distributed",
    "fpd_control.output",
    "fpd_control.lattice",
    "fpd_control.numerics",
    "fpd_control.lattice.networks",
    "fpd_control.plotting",
    "fpd_control.cli",
)

STRUCTURE = {"GL06", "GL07", "GL08", "GL09", "GL10"}
SUMMARY = {"SS01", "SS02", "SS03", "SS04", "SS06"}
PARAMETERS = {f"PR{i:02d}" for i in range(1, 11)}
RETURNS = {"RT01", "RT03", "RT04", "RT05", "YD01"}
SEE_ALSO = {"SA02", "SA03", "SA04"}
EXAMPLES = {"EX01"}
CHECKS = STRUCTURE | SUMMARY | PARAMETERS | RETURNS | SEE_ALSO | EXAMPLES

#: A property's summary may lead with its type, "(m, n) ndarray: mean gain ...".
TYPED_SUMMARY = re.compile(r"[^:\n]{1,60}: \S")


class Public(typing.NamedTuple):
    """One public object: the name a user reaches it by, the object, what kind it is."""

    name: str
    obj: object
    kind: str  # 'function', 'class', 'method' or 'property'


def is_record(cls):
    """A dataclass or named tuple: the fields are its parameters and its attributes."""
    return dataclasses.is_dataclass(cls) or (issubclass(cls, tuple) and hasattr(cls, "_fields"))


def is_exception(cls):
    return issubclass(cls, BaseException)


def members(cls, package):
    """Public methods and properties of ``cls`` defined in ``package`` (not inherited from
    python-control or the standard library), as (name, object, kind)."""
    seen = set()
    for klass in cls.__mro__:
        if not klass.__module__.startswith(package):
            continue
        for name, value in vars(klass).items():
            if name.startswith("_") or name in seen:
                continue
            seen.add(name)
            if isinstance(value, (property, functools.cached_property)):
                yield name, value, "property"
            elif isinstance(value, (classmethod, staticmethod)):
                yield name, value.__func__, "method"
            elif inspect.isfunction(value):
                yield name, value, "method"


def public_objects(packages=PACKAGES, package="fpd_control"):
    """Every public object of ``packages``, once each, under the first name it is found by."""
    found, ids = [], set()

    def add(name, obj, kind):
        if id(obj) not in ids:
            ids.add(id(obj))
            found.append(Public(name, obj, kind))

    for module_name in packages:
        module = importlib.import_module(module_name)
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj):
                add(f"{module_name}.{name}", obj, "class")
                for member, value, kind in members(obj, package):
                    add(f"{module_name}.{name}.{member}", value, kind)
            elif callable(obj):
                add(f"{module_name}.{name}", obj, "function")
    return found


def documented_names(entries):
    """The names of a numpydoc section's entries (``A, B : ...`` documents two)."""
    return [n.strip().replace("\\", "") for entry in entries for n in entry.name.split(",")]


def as_set(names):
    """``{'a', 'b'}`` in the given order (numpydoc prints a set, in no fixed order)."""
    return "{" + ", ".join(map(repr, names)) + "}"


class Validator(numpydoc.validate.Validator):
    """numpydoc's validator with the corrections listed in the module docstring."""

    def __init__(self, obj_name):  # numpydoc passes the object as obj_name
        super().__init__(get_doc_object(obj_name))

    @property
    def source_file_def_line(self):
        try:
            return super().source_file_def_line
        except StopIteration:  # property(lambda self: ...): no def line to find
            target = getattr(self.code_obj, "fget", self.code_obj)
            return inspect.getsourcelines(target)[1]

    def _documented_parameters(self):
        names = list(self.doc_all_parameters)
        if inspect.isclass(self.obj):
            if is_record(self.obj):
                names += documented_names(self.doc["Attributes"])
            init = vars(self.obj).get("__init__")
            if not names and init is not None and init.__doc__:
                names = list(Validator(init).doc_all_parameters)
        return [n.replace("\\", "") for n in names]

    @property
    def parameter_mismatches(self):
        if inspect.isclass(self.obj) and is_exception(self.obj):
            return []
        signature = self.signature_parameters
        named = [p for p in signature if not p.startswith("*")]
        catch_alls = [p for p in signature if p.startswith("*")]
        documented = self._documented_parameters()
        extra = [p for p in documented if p not in signature]
        missing = [p for p in named if p not in documented]
        if not extra:  # a catch-all stands for nothing documented: it needs its own entry
            missing += [p for p in catch_alls if p not in documented]
        errors = []
        if missing:
            errors.append(numpydoc.validate.error("PR01", missing_params=as_set(missing)))
        if extra and not catch_alls:
            errors.append(numpydoc.validate.error("PR02", unknown_params=as_set(extra)))
        order = [p for p in documented if p in named]
        record = inspect.isclass(self.obj) and is_record(self.obj)
        if not missing and not record and order != named:
            errors.append(
                numpydoc.validate.error(
                    "PR03", actual_params=tuple(named), documented_params=tuple(order)
                )
            )
        return errors


def problems(public):
    """The failed checks of one public object, as ``'CODE message'`` strings."""
    result = numpydoc.validate.validate(public.obj, validator_cls=Validator)
    codes = set(CHECKS)
    obj = public.obj
    if public.kind in ("method", "property") or (
        public.kind == "class" and (is_exception(obj) or is_record(obj))
    ):
        codes -= EXAMPLES
    if public.kind == "property" and TYPED_SUMMARY.match(result["docstring"]):
        codes -= {"SS02"}
    return [f"{code} {message}" for code, message in result["errors"] if code in codes]


def where(obj):
    target = getattr(obj, "fget", None) or getattr(obj, "func", None) or obj
    try:
        path = inspect.getsourcefile(target)
        line = inspect.getsourcelines(target)[1]
    except (OSError, TypeError):
        return "?"
    path = pathlib.Path(path)
    return f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:{line}"


def report(failures):
    count = sum(len(errs) for _, errs in failures)
    lines = [
        f"numpydoc validation found {count} problems in {len(failures)} public docstrings "
        "(the checks are listed in tests/test_docstrings.py):"
    ]
    for public, errs in failures:
        lines.append(f"{public.name} ({where(public.obj)})")
        lines += [f"    {e}" for e in errs]
    return "\n".join(lines)


def test_every_public_docstring_passes_numpydoc_validation():
    failures = [(p, errs) for p in public_objects() if (errs := problems(p))]
    if failures:
        pytest.fail(report(failures), pytrace=False)


# ---------------------------------------------------------------------------------------------
# The check itself: it sees the whole API, flags what it should, and only that


def test_the_check_sees_every_public_name_method_and_property():
    import fpd_control
    from fpd_control import cli, numerics, plotting
    from fpd_control.lattice import networks

    found = public_objects()
    names = {p.name: p.kind for p in found}
    kinds = {id(p.obj): p.kind for p in found}
    for name in fpd_control.__all__:
        assert f"fpd_control.{name}" in names, name
    assert names["fpd_control.DistributedFPD.fit"] == "method"
    assert names["fpd_control.FPDDesign.load"] == "method"  # a classmethod
    assert names["fpd_control.OutputFPDDesign.K"] == "property"  # property(lambda ...)
    for module in (numerics, networks, plotting, cli):
        for name in module.__all__:
            obj = getattr(module, name)
            if callable(obj):
                assert kinds[id(obj)] in ("function", "class"), f"{module.__name__}.{name}"
    # python-control's methods are not ours to check; one object, one entry
    assert "fpd_control.FPDController.forced_response" not in names
    assert "fpd_control.FPDController.feedback" not in names
    assert len(found) == len(kinds)


def _codes(obj, kind="function"):
    return sorted({e.split()[0] for e in problems(Public("example", obj, kind))})


def _member(cls, name):
    """A method or property of ``cls`` as the check finds it."""
    ((obj, kind),) = [(v, k) for n, v, k in members(cls, cls.__module__) if n == name]
    return obj, kind


def complete(x, y=1):
    """Add two numbers.

    Parameters
    ----------
    x : float
        First number.
    y : float, optional
        Second number.

    Returns
    -------
    float
        The sum.

    Examples
    --------
    >>> complete(1, 2)
    3
    """
    return x + y


def incomplete(x, y):
    """add two numbers

    Parameters
    ----------
    x : float
    z : float
        Not a parameter.
    """
    return x + y


def call_forms(*args, Sigma=None, **kwargs):
    """Design from ``sys`` or ``A, B``.

    Parameters
    ----------
    sys : object
        The plant. Alternatively ``A, B``.
    A, B : array_like
        Its matrices.
    Sigma : float
        A covariance.

    Returns
    -------
    tuple
        The arguments.

    Examples
    --------
    >>> call_forms(1, 2)
    ((1, 2), None)
    """
    return args, Sigma


def undocumented_catch_all(x, **kwargs):
    """Return ``x``.

    Parameters
    ----------
    x : float
        A number.

    Returns
    -------
    float
        ``x``.

    Examples
    --------
    >>> undocumented_catch_all(1)
    1
    """
    return x


@dataclasses.dataclass(frozen=True)
class Record:
    """A result.

    Attributes
    ----------
    a, b : float
        Two numbers.
    """

    a: float
    b: float

    double = property(lambda self: 2 * self.a, doc="float: twice ``a``.")

    @classmethod
    def make(cls, a):
        """Make a record of ``a`` twice.

        Parameters
        ----------
        a : float
            A number.
        """
        return cls(a, a)


class Documented:
    """A class documented in its constructor.

    Examples
    --------
    >>> Documented(1).x
    1
    """

    def __init__(self, x):
        """Store ``x``.

        Parameters
        ----------
        x : float
            A number.
        """
        self.x = x


def test_the_check_flags_missing_and_wrong_documentation():
    assert _codes(complete) == []
    # a wrong summary, an undocumented and an unknown parameter, no type or description, no
    # Returns of a function that returns, no Examples
    assert _codes(incomplete) == ["EX01", "PR01", "PR02", "PR07", "RT01", "SS02", "SS03"]
    # a catch-all that stands for no documented name needs its own entry
    assert _codes(undocumented_catch_all) == ["PR01"]
    # a classmethod is checked as a function: its Returns are required
    assert _codes(*_member(Record, "make")) == ["RT01"]
    # Examples are required of public functions and classes, not of methods
    assert "EX01" in _codes(incomplete, "function")
    assert "EX01" not in _codes(incomplete, "method")


def test_the_check_accepts_call_forms_records_lambda_properties_and_init_docstrings():
    assert _codes(call_forms) == []  # *args is sys / A, B; **kwargs then needs no entry
    assert _codes(Record, "class") == []  # fields under Attributes; no Examples of a record
    # property(lambda ...), a summary "type: description" (the type's case is the type's)
    assert _codes(*_member(Record, "double")) == []
    assert _codes(Documented, "class") == []  # parameters in __init__'s docstring
