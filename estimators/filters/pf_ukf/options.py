"""The options of the Liu-West particle filter + UKF (:class:`~estimators.filters.pf_ukf.filter.LiuWestPFUKF`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

from ...core.arguments import ArgumentError, unit_interval_arg
from ...core.options import EstimatorOptions
from ..gaussian import SigmaPoints
from .resampling import RESAMPLERS, liu_west_shrinkage

__all__ = ["PFUKFOptions"]


@dataclass(frozen=True)
class PFUKFOptions(EstimatorOptions):
    """The particle filter's options.

    ``num_particles``: particles ``M`` per run (an integer >= 2; default 1000: with 300 the cloud collapsed in
    the weakly identified mass direction of the four-wheel model in 1 of 32 held-out runs, ~0.5 % of the prior
    std left, 4-20 % off; see ``tests/test_calibration.py``); ``delta``: Liu-West discount factor in (1/3, 1]
    (default 0.9 -> a = 0.944, h^2 = 0.108; tuned: 0.995 collapsed the cloud on the four-wheel test, 0.8-0.9
    kept it calibrated); ``resample_threshold``: resample (and apply the kernel move) when ESS < threshold * M,
    in (0, 1] (default 0.5); ``resampler``: ``"systematic"`` (default), ``"stratified"``, ``"residual"``,
    ``"multinomial"``; ``min_rel_spread``: floor on the kernel standard deviation in log space (relative,
    finite and >= 0, default 1e-4) so a collapsed cloud can still move; ``sigma``: the state UKF's sigma points
    (flat keywords ``sigma_kind, alpha, beta, kappa``; filterpy's Merwe by default)."""

    ALIASES: ClassVar[Mapping[str, str]] = {"sigma_kind": "sigma.kind", "alpha": "sigma.alpha", "beta": "sigma.beta",
                                            "kappa": "sigma.kappa"}

    num_particles: int = 1000
    delta: float = 0.9
    resample_threshold: float = 0.5
    resampler: str = "systematic"
    min_rel_spread: float = 1e-4
    sigma: SigmaPoints = SigmaPoints()

    def __post_init__(self) -> None:
        super().__post_init__()
        M = self.num_particles
        if isinstance(M, bool) or not isinstance(M, (int, np.integer, float)) or int(M) != M or M < 2:
            raise ArgumentError(f"num_particles must be an integer >= 2, got {M!r}")
        object.__setattr__(self, "num_particles", int(M))
        liu_west_shrinkage(self.delta)
        unit_interval_arg(self.resample_threshold, "resample_threshold")
        if self.resampler not in RESAMPLERS:
            raise ArgumentError(f"unknown resampler {self.resampler!r}; valid resamplers are {list(RESAMPLERS)}")
        if not (isinstance(self.min_rel_spread, (int, float, np.integer, np.floating))
                and np.isfinite(self.min_rel_spread) and self.min_rel_spread >= 0):
            raise ArgumentError(f"min_rel_spread must be finite and >= 0, got {self.min_rel_spread!r}")
