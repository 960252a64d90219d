"""The options of the joint filters (:class:`~estimators.filters.joint.filters.JointEKF`,
:class:`~estimators.filters.joint.filters.JointUKF`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

from ...core.options import EstimatorOptions
from ..gaussian import SigmaPoints

__all__ = ["JointEKFOptions", "JointUKFOptions"]


@dataclass(frozen=True)
class JointEKFOptions(EstimatorOptions):
    """The joint EKF's options: those of every estimator."""


@dataclass(frozen=True)
class JointUKFOptions(EstimatorOptions):
    """The joint UKF's options: the sigma points of the augmented state (``sigma``, default Merwe ``alpha=1,
    beta=2, kappa=0``; flat keywords ``sigma_kind, alpha, beta, kappa``)."""

    ALIASES: ClassVar[Mapping[str, str]] = {"sigma_kind": "sigma.kind", "alpha": "sigma.alpha", "beta": "sigma.beta",
                                            "kappa": "sigma.kappa"}

    sigma: SigmaPoints = SigmaPoints()
