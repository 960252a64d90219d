"""The options of the dual filters (:class:`~estimators.filters.dual.ukf.DualUKF`,
:class:`~estimators.filters.dual.ekf.DualEKF` and the paper's variants): what both share
(:class:`DualOptions`) and each filter's own (:class:`DualUKFOptions`, :class:`DualEKFOptions`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

from ...core.arguments import ArgumentError
from ...core.options import EstimatorOptions, Options
from ..gaussian import SigmaPoints

__all__ = ["DualOptions", "DualUKFOptions", "DualEKFOptions", "PAPER_DUAL", "PARAM_INNOVATIONS"]

PARAM_INNOVATIONS = ("state", "measurement")


@dataclass(frozen=True)
class DualOptions(Options):
    """How the state and the parameter filter are coupled (see :mod:`estimators.filters.dual.ukf`).

    ``recurrent``: the recurrent sensitivity ``D = dx/dphi`` (Wan & Nelson), or the paper's one-step one;
    ``cross_covariance``: keep the state-parameter cross covariance ``D Pphi`` (re-anchor the state at the updated
    parameters; ``None``: the value of ``recurrent``; ``False`` with ``recurrent`` is the classic dual filter);
    ``param_innovation``: the parameter filter's innovation covariance, ``"state"`` (the state filter's ``S_x``)
    or ``"measurement"`` (the paper's ``R``)."""

    recurrent: bool = True
    cross_covariance: bool | None = None
    param_innovation: str = "state"

    def __post_init__(self) -> None:
        if self.param_innovation not in PARAM_INNOVATIONS:
            raise ArgumentError(f"param_innovation must be 'state' or 'measurement', got {self.param_innovation!r}")
        if self.cross_covariance and not self.recurrent:
            raise ArgumentError("cross_covariance=True needs the recurrent sensitivity (recurrent=True), "
                                f"got recurrent={self.recurrent!r}")

    @property
    def cross(self) -> bool:
        """Whether the cross covariance is kept (``cross_covariance``, by default ``recurrent``)."""
        return bool(self.recurrent if self.cross_covariance is None else self.cross_covariance)


#: the paper's Algorithms 1 and 2 (typos corrected only): one-step derivative, no cross covariance, ``R``
PAPER_DUAL = DualOptions(recurrent=False, cross_covariance=False, param_innovation="measurement")

_DUAL_ALIASES = {"recurrent": "dual.recurrent", "cross_covariance": "dual.cross_covariance",
                 "param_innovation": "dual.param_innovation"}


@dataclass(frozen=True)
class DualUKFOptions(EstimatorOptions):
    """The dual UKF's options: the state UKF's sigma points (``state_sigma``, default Merwe ``alpha=1, beta=2,
    kappa=0``: all covariance weights non-negative), the parameter UKF's (``param_sigma``; its ``kind=None``
    takes the state points' kind), ``redraw`` the state sigma points after the prediction (as filterpy), and the
    coupling (``dual``). Flat keywords: ``sigma_kind, alpha, beta, kappa``, ``param_sigma_kind, param_alpha,
    param_beta, param_kappa``, ``recurrent, cross_covariance, param_innovation``."""

    ALIASES: ClassVar[Mapping[str, str]] = {
        "sigma_kind": "state_sigma.kind", "alpha": "state_sigma.alpha", "beta": "state_sigma.beta",
        "kappa": "state_sigma.kappa", "param_sigma_kind": "param_sigma.kind", "param_alpha": "param_sigma.alpha",
        "param_beta": "param_sigma.beta", "param_kappa": "param_sigma.kappa", **_DUAL_ALIASES}

    state_sigma: SigmaPoints = SigmaPoints()
    param_sigma: SigmaPoints = SigmaPoints(kind=None)
    redraw: bool = True
    dual: DualOptions = DualOptions()

    @property
    def param_points(self) -> SigmaPoints:
        """The parameter sigma points with their kind resolved."""
        p = self.param_sigma
        return p if p.kind is not None else SigmaPoints(self.state_sigma.kind, p.alpha, p.beta, p.kappa)


@dataclass(frozen=True)
class DualEKFOptions(EstimatorOptions):
    """The dual EKF's options: the coupling (``dual``; flat keywords ``recurrent, cross_covariance,
    param_innovation``)."""

    ALIASES: ClassVar[Mapping[str, str]] = dict(_DUAL_ALIASES)

    dual: DualOptions = DualOptions()
