"""PLACEHOLDER: being written (issue 2, item 6)."""
__all__ = ["simulate", "SimulationResult"]
class SimulationResult: pass
def simulate(*a, **k): raise NotImplementedError
