"""PLACEHOLDER: being written (issue 4)."""
__all__ = ["coupled_map_lattice", "cml_jacobian", "cml_fixed_point", "pinning_matrix"]
def coupled_map_lattice(*a, **k): raise NotImplementedError
def cml_jacobian(*a, **k): raise NotImplementedError
def cml_fixed_point(*a, **k): raise NotImplementedError
def pinning_matrix(*a, **k): raise NotImplementedError
