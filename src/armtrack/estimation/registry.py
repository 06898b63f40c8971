"""The estimator registry: every family by the name a scenario file uses.

``ESTIMATORS`` maps a name to the family class (pure ``init`` / ``predict`` /
``update`` / ``step`` / ``estimate``); :func:`get_estimator` looks one up and
:func:`make_params` builds its params.
"""

from __future__ import annotations

from ..errors import InputError
from .imm import InteractingMultipleModel
from .kalman import ExtendedKalmanFilter, KalmanFilter, UnscentedKalmanFilter
from .particle import AuxiliaryPF, BootstrapPF, GaussianSumPF, RegularizedPF
from .proposal import LinearizedProposalPF
from .rbpf import RaoBlackwellPF

__all__ = ["ESTIMATORS", "get_estimator", "make_params"]

#: Estimator families by the name a scenario's ``[estimator] type`` (and :func:`get_estimator`) uses.
ESTIMATORS = {
    "sir": BootstrapPF,
    "regularized": RegularizedPF,
    "auxiliary": AuxiliaryPF,
    "gspf": GaussianSumPF,
    "lpf": LinearizedProposalPF,
    "kf": KalmanFilter,
    "ekf": ExtendedKalmanFilter,
    "ukf": UnscentedKalmanFilter,
    "imm": InteractingMultipleModel,
    "rbpf": RaoBlackwellPF,
}


def get_estimator(name: str):
    """Estimator family class by registry name.

    Raises
    ------
    InputError
        For an unknown name; the message lists the valid ones.
    """
    try:
        return ESTIMATORS[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown estimator {name!r}; valid names: {', '.join(sorted(ESTIMATORS))}"
        ) from None


def make_params(name: str, motion, measurement, **options):
    """Build the params dataclass of estimator ``name``.

    Parameters
    ----------
    name : str
        Registry name.
    motion : LinearMotion
    measurement : MeasurementModel
    **options
        Family-specific fields (``n_particles``, ``resampler``, ...).
    """
    cls = get_estimator(name).Params
    try:
        return cls(motion, measurement, **options)
    except TypeError as exc:
        import dataclasses

        valid = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in ("motion", "measurement")]
        raise InputError(f"bad options for estimator {name!r} ({exc}); valid options: {', '.join(valid)}") from None
