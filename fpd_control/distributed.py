"""PLACEHOLDER: being written (issue 3)."""
__all__ = ["Subsystem", "DistributedFPD"]
class Subsystem: pass
class DistributedFPD: pass
