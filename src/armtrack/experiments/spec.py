"""The typed scenario: a frozen dataclass tree, one class per TOML section.

:class:`ScenarioSpec` is what a scenario file means once checked
(:func:`armtrack.experiments.schema.parse_scenario` builds it); every field
carries its TOML type, unit, default and valid values in its metadata, which
``armtrack schema`` prints.  Valid names are read from the registries that
resolve them (:func:`names`), never written out here.

Free-form tables (controller, reference and target parameters, disturbance
fields, estimator options) are :class:`~armtrack.experiments.schema_checks.FrozenMap`
of frozen TOML values (arrays as tuples); :meth:`ScenarioSpec.to_dict` gives
back the resolved scenario as plain TOML data (the ``scenario.resolved.toml``
of a run, and what sweeps override by dotted path).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from armtrack.experiments.schema_checks import FrozenMap, thaw

__all__ = ["ScenarioSpec", "RobotSpec", "PlantSpec", "ReferenceSpec", "InitialSpec", "ControllerSpec",
           "DisturbanceSpec", "TargetSpec", "CameraSpec", "EstimatorSpec", "MetricsSpec", "OutputSpec",
           "VerifySpec", "SECTIONS", "names", "toml_default", "REQUIRED", "ABSENT"]


class _Marker:
    def __init__(self, text):
        self.text = text

    def __repr__(self):
        return self.text


#: Field defaults that are not values: the field must be given / is left out when not given.
REQUIRED, ABSENT = _Marker("required"), _Marker("optional")


# --------------------------------------------------------------- registries
def names(kind: str) -> tuple:
    """The valid names of a choice in a scenario file, from the registry that resolves them.

    ``kind`` is one of ``controller``, ``plant``, ``integrator``, ``command``,
    ``reference``, ``target``, ``disturbance``, ``estimator``, ``motion``,
    ``robust``, ``resampler``, ``space``.
    """
    if kind == "controller":
        from armtrack.control.base import registered_controllers
        return tuple(registered_controllers())
    if kind == "plant":
        from armtrack.sim.plants import PLANTS
        return tuple(PLANTS)
    if kind == "integrator":
        from armtrack.sim.integrators import INTEGRATORS
        return tuple(INTEGRATORS)
    if kind == "command":
        from armtrack.sim.plants import KinematicPlant
        return tuple(KinematicPlant.ORDERS)
    if kind == "reference":
        from armtrack.trajectory import REFERENCES
        return tuple(sorted(REFERENCES))
    if kind == "target":
        from armtrack.trajectory import TARGETS
        return tuple(sorted(TARGETS))
    if kind == "disturbance":
        from armtrack.sim.disturbances import DISTURBANCES
        return tuple(DISTURBANCES)
    if kind == "estimator":
        from armtrack.experiments.tracking_spec import ESTIMATOR_KINDS
        # the bound rows (oracle, true-model KF) need the truth / the target's model: reproductions only
        return tuple(k for k in ESTIMATOR_KINDS if k not in ("oracle", "true_kf"))
    if kind == "motion":
        from armtrack.experiments.tracking_spec import MOTIONS
        return tuple(MOTIONS)
    if kind == "robust":
        from armtrack.sensing.likelihood import ROBUST_MODELS
        return tuple(ROBUST_MODELS)
    if kind == "resampler":
        from armtrack.estimation.resampling import RESAMPLERS
        return tuple(RESAMPLERS)
    if kind == "space":
        return ("task", "joint")
    raise KeyError(kind)


def _f(default=None, *, type, unit="", doc="", valid=None, toml=None):
    """A spec field: Python ``default``; TOML ``type``, ``unit``, ``valid`` (a range text, or a registry
    kind for :func:`names`), ``doc`` and the TOML default ``toml`` (``default`` when not given)."""
    return field(default=default, metadata={"toml": default if toml is None else toml, "type": type,
                                            "unit": unit, "doc": doc, "valid": valid})


def toml_default(cls, name: str):
    """The default a file gets for field ``name`` of section ``cls`` (or REQUIRED / ABSENT)."""
    return {f.name: f for f in dataclasses.fields(cls)}[name].metadata["toml"]


def _table_dict(obj, skip=()) -> dict:
    """A section as TOML data: fields that are None are left out (not given, or not applicable)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.name in skip or v is None:
            continue
        out[f.name] = thaw(v)
    return out


# --------------------------------------------------------------- sections
@dataclass(frozen=True)
class RobotSpec:
    """``[robot]``: the arm."""

    model: str = _f("", type="string", toml=REQUIRED,
                    doc="zoo name (armtrack models), or a .toml / .urdf file relative to the scenario")
    payload: float = _f(0.0, type="number >= 0", unit="kg", doc="payload at the tool from t = 0")


@dataclass(frozen=True)
class PlantSpec:
    """``[plant]``: what is simulated.  Rigid-body fields are None on a kinematic plant and vice versa."""

    type: str = _f("rigid_body", type="string", valid="plant")
    integrator: str = _f("rk4", type="string", valid="integrator")
    friction: bool | None = _f(None, type="bool", toml=True, doc="rigid_body only: joint friction")
    saturate: bool | None = _f(None, type="bool", toml=True, doc="rigid_body only: clip torques to the limits")
    command: str | None = _f(None, type="string", toml="position", valid="command", doc="kinematic only")
    order: int | None = _f(None, type="integer", toml=1, valid="position: 1, 2; velocity: 0, 1",
                           doc="kinematic only: servo order")
    time_constant: float | None = _f(None, type="number > 0", unit="s", toml=0.05,
                                     doc="kinematic only: first-order lag")
    wn: float | None = _f(None, type="number > 0", unit="rad/s", toml=30.0, doc="kinematic only: second order")
    zeta: float | None = _f(None, type="number >= 0", toml=1.0, doc="kinematic only: second-order damping")


@dataclass(frozen=True)
class ReferenceSpec:
    """``[reference]``: a trajectory to follow (exactly one of [reference] or [target])."""

    type: str = _f("", type="string", toml=REQUIRED, valid="reference")
    space: str = _f("task", type="string", valid="space",
                    doc="task: tool position (2 or 3 coordinates, IK for joint controllers); joint: n angles")
    params: FrozenMap = _f(FrozenMap(), type="table", toml=FrozenMap(),
                           doc="the reference's parameters (see the table by type); file paths relative "
                               "to the scenario")


@dataclass(frozen=True)
class InitialSpec:
    """``[initial]``: the start state (q0 or x0, not both)."""

    q0: tuple | None = _f(None, type="n numbers", unit="rad", toml=ABSENT,
                          doc="start configuration (default: the reference's start)")
    qd0: tuple | None = _f(None, type="n numbers", unit="rad/s", toml=ABSENT, doc="start joint velocity (zero)")
    x0: tuple | None = _f(None, type="3 numbers", unit="m", toml=ABSENT,
                          doc="start tool position (IK, the branch nearest the reference's)")
    ik_guess: tuple | None = _f(None, type="n numbers", unit="rad", toml=ABSENT,
                                doc="task references: the IK branch nearest this is followed")


@dataclass(frozen=True)
class ControllerSpec:
    """``[controller]``: the control law and its parameters."""

    type: str = _f("", type="string", toml=REQUIRED, valid="controller")
    params: FrozenMap = _f(FrozenMap(), type="table", toml=FrozenMap(),
                           doc="fields of the family's Params (see the table by type)")
    model_scale: float = _f(1.0, type="number > 0",
                            doc="the controller's model = true masses x this (model mismatch)")
    rate: float | None = _f(None, type="number > 0", unit="Hz", toml=ABSENT, valid="plant rate / an integer",
                            doc="default: every plant step")


@dataclass(frozen=True)
class DisturbanceSpec:
    """One ``[[disturbances]]`` entry: its type and the fields given (see the table by type)."""

    type: str = _f("", type="string", toml=REQUIRED, valid="disturbance")
    values: FrozenMap = _f(FrozenMap(), type="by type", toml=FrozenMap(),
                           doc="the type's fields, beside type in the same table")

    def to_dict(self) -> dict:
        return {"type": self.type, **thaw(self.values)}


@dataclass(frozen=True)
class TargetSpec:
    """``[target]``: a moving target seen by the stereo camera (vision tracking)."""

    type: str = _f("", type="string", toml=REQUIRED, valid="target")
    params: FrozenMap = _f(FrozenMap(), type="table", toml=FrozenMap(), doc="the target's parameters")
    offset: tuple = _f((0.0, 0.0, 0.0), type="3 numbers", unit="m", doc="tool point = target + offset")


@dataclass(frozen=True)
class CameraSpec:
    """``[camera]``: the eye-to-hand stereo rig and its imperfections (with a [target] only)."""

    fps: float = _f(30.0, type="number", unit="1/s", valid="[0.1, 1000]")
    baseline: float = _f(0.2, type="number", unit="m", valid="[0.001, 10]")
    sigma_px: float = _f(0.5, type="number >= 0", unit="px", doc="pixel noise")
    latency_frames: int = _f(2, type="integer", valid="[0, 1000]")
    p_drop: float = _f(0.02, type="number", valid="[0, 1]", doc="probability a frame is lost")
    p_outlier: float = _f(0.0, type="number", valid="[0, 1]", doc="probability a detection is uniform over the image")
    quantize: bool = _f(False, type="bool", doc="round pixels to integers")
    noise: str = _f("gaussian", type="string", valid="gaussian, student_t", doc="pixel noise distribution")
    nu: float = _f(3.0, type="number > 0", doc="Student-t degrees of freedom (noise = student_t)")
    p_mismatch: float = _f(0.0, type="number", valid="[0, 1]", doc="probability of a wrong stereo match per frame")
    mismatch_px: tuple = _f((2.0, 8.0), type="2 numbers", unit="px", valid="0 <= lo <= hi",
                            doc="disparity error of a wrong match, uniform in [lo, hi], random sign")
    occlusion_rate: float = _f(0.0, type="number >= 0", unit="1/s", doc="occlusion bursts per second")
    occlusion_s: float = _f(1.0, type="number > 0", unit="s", doc="length of an occlusion burst")


@dataclass(frozen=True)
class EstimatorSpec:
    """``[estimator]``: how pixels become a target estimate (with a [target] only)."""

    type: str = _f("gspf", type="string", valid="estimator",
                   doc="raw: triangulation, no filter; kf (linear) cannot use stereo pixels: ekf or ukf; "
                       "imm: a CV mode (q = 0.002) and the motion model (ca or singer), 2 % switching per frame; "
                       "rbpf: the same modes, a Kalman filter per particle, the noise model of estimator.robust")
    motion: str = _f("cv", type="string", valid="motion")
    q: float = _f(0.02, type="number >= 0", unit="m^2/s^3 (cv), m^2/s^5 (ca), m^2/s^4 (singer)",
                  doc="motion-model noise density (singer: the acceleration variance)")
    tau: float = _f(1.0, type="number > 0", unit="s", doc="Singer manoeuvre time constant")
    feedforward: str = _f("acc", type="string", valid="vel, acc",
                          doc="joint rates the reference carries between frames")
    blend: bool = _f(True, type="bool", doc="C2 blend of consecutive frames' predictions (no jumps)")
    initiation: str = _f("two_point", type="string", valid="two_point, single",
                         doc="gated two-point track start, or from the first point")
    max_coast_s: float = _f(0.5, type="number > 0", unit="s",
                            doc="no measurement for longer: hold the command, restart the track on reappearance")
    gate: bool = _f(True, type="bool",
                    doc="Gaussian-likelihood filters skip a frame outside the chi-square(3) 0.999 validation gate")
    max_misses: int = _f(3, type="integer", valid="[0, 1000]",
                         doc="delete and restart a track after this many gate misses in a row (0: never)")
    predict: bool = _f(True, type="bool", doc="compensate the latency by prediction")
    extra_delay_s: float = _f(0.0, type="number", unit="s", valid="[0, 10]")
    robust: str = _f("gaussian", type="string", valid="robust", doc="pixel likelihood of the particle filters")
    options: FrozenMap = _f(FrozenMap(), type="table", toml=FrozenMap(),
                            doc="the family's options (see the table by type)")


@dataclass(frozen=True)
class MetricsSpec:
    """``[metrics]``."""

    threshold: float = _f(0.01, type="number > 0", unit="m or rad", doc="convergence band (task / joint error)")
    window: tuple | None = _f(None, type="2 numbers", unit="s", toml=ABSENT, valid="0 <= start < end",
                              doc="RMS window")


@dataclass(frozen=True)
class OutputSpec:
    """``[output]``."""

    log_every: int = _f(10, type="integer >= 1", doc="log every k-th plant step")


@dataclass(frozen=True)
class VerifySpec:
    """``[verify]``: check the run offline against a cell."""

    cell: str = _f("", type="string", toml=REQUIRED, doc="cell TOML file, relative to the scenario")


@dataclass(frozen=True)
class ScenarioSpec:
    """A checked scenario: the whole experiment, immutable.

    ``robot_model`` is the robot loaded while checking (the model is loaded
    once per run); ``file`` the file it came from.  Neither is part of the
    scenario's value (equality, :meth:`to_dict`).
    """

    name: str = _f("scenario", type="string", toml="file stem", doc="default: the file name without .toml")
    duration: float = _f(0.0, type="number", unit="s", toml=REQUIRED, valid="(0, 3600]")
    robot: RobotSpec = _f(RobotSpec(), type="table", toml=REQUIRED)
    controller: ControllerSpec = _f(ControllerSpec(), type="table", toml=REQUIRED)
    description: str | None = _f(None, type="string", toml=ABSENT)
    seed: int = _f(0, type="integer", valid="[0, 2^63 - 1]",
                   doc="episode b uses seed + b; each component of an episode has its own stream (armtrack.streams)")
    dt: float = _f(1e-3, type="number", unit="s", valid="[1e-6, 0.1]", doc="plant step")
    episodes: int = _f(1, type="integer", valid="[1, 100000]",
                       doc="B episodes simulated together (duration / dt x episodes <= 5e6)")
    plant: PlantSpec = _f(PlantSpec(), type="table")
    reference: ReferenceSpec | None = _f(None, type="table", toml=ABSENT)
    target: TargetSpec | None = _f(None, type="table", toml=ABSENT)
    camera: CameraSpec | None = _f(None, type="table", toml=ABSENT)
    estimator: EstimatorSpec | None = _f(None, type="table", toml=ABSENT)
    initial: InitialSpec = _f(InitialSpec(), type="table")
    disturbances: tuple = _f((), type="array of tables", toml=())
    metrics: MetricsSpec = _f(MetricsSpec(), type="table")
    output: OutputSpec = _f(OutputSpec(), type="table")
    verify: VerifySpec | None = _f(None, type="table", toml=ABSENT)
    file: str | None = field(default=None, compare=False, repr=False)
    robot_model: object = field(default=None, compare=False, repr=False)

    @property
    def tracking(self) -> bool:
        """A vision-tracking scenario ([target]) rather than a reference to follow."""
        return self.reference is None

    def to_dict(self) -> dict:
        """The resolved scenario as TOML data (the old validator's dict, key for key)."""
        out = {"name": self.name}
        if self.description is not None:
            out["description"] = self.description
        out.update(seed=self.seed, duration=self.duration, dt=self.dt, episodes=self.episodes,
                   robot=_table_dict(self.robot), plant=_table_dict(self.plant))
        if self.reference is not None:
            out["reference"] = _table_dict(self.reference)
        else:
            out["reference"] = None
            out.update(target=_table_dict(self.target), camera=_table_dict(self.camera),
                       estimator=_table_dict(self.estimator))
        out["initial"] = _table_dict(self.initial)
        ctrl = {"type": self.controller.type, "params": thaw(self.controller.params),
                "model_scale": self.controller.model_scale}
        if self.controller.rate is not None:
            ctrl["rate"] = self.controller.rate
        out["controller"] = ctrl
        out["disturbances"] = [d.to_dict() for d in self.disturbances]
        out["metrics"] = _table_dict(self.metrics)
        out["output"] = _table_dict(self.output)
        if self.verify is not None:
            out["verify"] = _table_dict(self.verify)
        return out


#: Every section in file order: (TOML name, class); ``""`` is the top level.
SECTIONS = (("", ScenarioSpec), ("robot", RobotSpec), ("plant", PlantSpec), ("reference", ReferenceSpec),
            ("target", TargetSpec), ("camera", CameraSpec), ("estimator", EstimatorSpec),
            ("initial", InitialSpec), ("controller", ControllerSpec), ("disturbances", DisturbanceSpec),
            ("metrics", MetricsSpec), ("output", OutputSpec), ("verify", VerifySpec))
