"""armtrack.estimation: particle filters, Kalman baselines, motion models.

Every estimator family is reachable by a registry name used in scenario
files::

    >>> from armtrack.estimation import ESTIMATORS
    >>> sorted(ESTIMATORS)
    ['auxiliary', 'ekf', 'gspf', 'imm', 'kf', 'lpf', 'rbpf', 'regularized', 'sir', 'ukf']

``get_estimator(name)`` returns the family class (pure ``init`` / ``predict`` /
``update`` / ``step`` / ``estimate``), ``make_params(name, motion,
measurement, **options)`` its params, and :class:`Tracker` is a stateful shell
with ``reset(seed)``.
"""

from __future__ import annotations

from .base import (
    LOG_UNDERFLOW,
    Estimate,
    Estimator,
    GaussianMeasurement,
    LogLikelihoodMeasurement,
    MeasurementModel,
    position_measurement,
    run_filter,
    weighted_mean_cov,
)
from .imm import IMMParams, IMMState, InteractingMultipleModel, imm_loglik, mode_probabilities
from .rbpf import NoiseClasses, RaoBlackwellPF, RBPFParams, RBPFState, noise_classes, rbpf_mode_probabilities, student_t_scales
from .kalman import (
    ExtendedKalmanFilter,
    GaussianState,
    KalmanFilter,
    KalmanParams,
    UKFParams,
    UnscentedKalmanFilter,
)
from .motion import (
    MOTION_MODELS,
    LinearMotion,
    constant_acceleration,
    constant_velocity,
    motion_model,
    sample_process_noise,
    singer,
)
from .particle import (
    AuxiliaryPF,
    BootstrapPF,
    GaussianSumPF,
    GSPFParams,
    MixtureState,
    ParticleState,
    PFParams,
    RegularizedPF,
    RegularizedPFParams,
)
from .proposal import LinearizedProposalPF, LPFParams
from .registry import ESTIMATORS, get_estimator, make_params
from .resampling import RESAMPLERS, effective_sample_size, get_resampler
from .tracker import Tracker

__all__ = [
    "ESTIMATORS",
    "get_estimator",
    "make_params",
    "Estimate",
    "Estimator",
    "MeasurementModel",
    "GaussianMeasurement",
    "LogLikelihoodMeasurement",
    "position_measurement",
    "Tracker",
    "run_filter",
    "weighted_mean_cov",
    "LOG_UNDERFLOW",
    "LinearMotion",
    "constant_velocity",
    "constant_acceleration",
    "singer",
    "motion_model",
    "sample_process_noise",
    "MOTION_MODELS",
    "PFParams",
    "RegularizedPFParams",
    "GSPFParams",
    "ParticleState",
    "MixtureState",
    "BootstrapPF",
    "RegularizedPF",
    "AuxiliaryPF",
    "GaussianSumPF",
    "LPFParams",
    "LinearizedProposalPF",
    "KalmanParams",
    "UKFParams",
    "GaussianState",
    "KalmanFilter",
    "ExtendedKalmanFilter",
    "UnscentedKalmanFilter",
    "IMMParams",
    "IMMState",
    "InteractingMultipleModel",
    "mode_probabilities",
    "imm_loglik",
    "RBPFParams",
    "RBPFState",
    "RaoBlackwellPF",
    "NoiseClasses",
    "noise_classes",
    "rbpf_mode_probabilities",
    "student_t_scales",
    "RESAMPLERS",
    "get_resampler",
    "effective_sample_size",
]
