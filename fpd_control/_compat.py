"""The module paths of the flat layout, kept importable.

Before 0.1.0 every module sat directly in ``fpd_control/`` (``fpd_control.riccati``,
``fpd_control.networks``, ...). The modules now live in subpackages that show the layers;
importing an old path gives the module at its new place, with a ``DeprecationWarning`` that
names it. Public names are unchanged either way: ``import fpd_control as fpd; fpd.<name>``.
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: Old module path -> new module path.
MOVED = {
    "fpd_control._validation": "fpd_control.numerics.validation",
    "fpd_control._covariance": "fpd_control.numerics.node_covariance",
    "fpd_control.riccati": "fpd_control.numerics.riccati",
    "fpd_control.stability": "fpd_control.numerics.stability",
    "fpd_control.evaluation": "fpd_control.numerics.kl",
    "fpd_control.controller": "fpd_control.design.controller",
    "fpd_control.simulation": "fpd_control.design.simulation",
    "fpd_control.output_feedback": "fpd_control.output",
    "fpd_control.distributed_output": "fpd_control.distributed.output",
    "fpd_control.subsystem": "fpd_control.distributed.subsystem",
    "fpd_control.layout": "fpd_control.distributed.layout",
    "fpd_control.partition": "fpd_control.distributed.partition",
    "fpd_control.circulant": "fpd_control.distributed.circulant",
    "fpd_control.networks": "fpd_control.lattice.networks",
    "fpd_control.closed_loop": "fpd_control.lattice.closed_loop",
}


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old module path and loads the module at its new place."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = MOVED[spec.name]
        warnings.warn(
            f"{spec.name} moved to {new} in fpd_control 0.1.0; import it from there "
            "(the old path will be removed in a later release)",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.import_module(new)

    def exec_module(self, module):
        """Nothing to run: the module was imported at its new place."""


def install():
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedModuleFinder())
