"""PLACEHOLDER: being written (issue 2, item 5)."""
__all__ = ["FPDController", "fpd_controller", "create_fpd_iosystem"]
class FPDController: pass
def fpd_controller(*a, **k): raise NotImplementedError
def create_fpd_iosystem(*a, **k): raise NotImplementedError
