"""Distributed fully probabilistic design by message passing (paper §III-B).

Subsystems and their vectorised table (:mod:`~fpd_control.distributed.subsystem`), windows
and the message operator of eq (35) (:mod:`~fpd_control.distributed.layout`), partitions of a
network into blocks (:mod:`~fpd_control.distributed.partition`), the estimator
``DistributedFPD`` (:mod:`~fpd_control.distributed.estimator`), the exact design of spatially
invariant networks (:mod:`~fpd_control.distributed.circulant`) and local Kalman filters on top
of a fit (:mod:`~fpd_control.distributed.output`).

The estimator's jobs, in the order of the paper: the local problems and ideals, eqs 26-27
(:mod:`~fpd_control.distributed.problems`); one round of message passing, eqs 31-35
(:mod:`~fpd_control.distributed.rounds`), its tasks on executors
(:mod:`~fpd_control.distributed.executors`); the rounds until the gains agree, with their
safeguards (:mod:`~fpd_control.distributed.fit`); what went wrong
(:mod:`~fpd_control.distributed.diagnosis`); the stability certificate
(:mod:`~fpd_control.distributed.certificate`); the local and global views of a design
(:mod:`~fpd_control.distributed.views`).

Layer: may import :mod:`fpd_control.output`, :mod:`fpd_control.design`,
:mod:`fpd_control.numerics` and :mod:`fpd_control.errors`.
"""

from .circulant import CirculantDesign, circulant_design
from .estimator import DistributedFPD
from .output import DistributedOutputDesign, LocalFilter, distributed_output_design
from .partition import partition
from .subsystem import Subsystem

__all__ = [
    "CirculantDesign",
    "circulant_design",
    "DistributedFPD",
    "DistributedOutputDesign",
    "LocalFilter",
    "distributed_output_design",
    "partition",
    "Subsystem",
]
