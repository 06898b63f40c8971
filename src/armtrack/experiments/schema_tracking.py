"""The vision-tracking sections of a scenario file: ``[target]``, ``[camera]``, ``[estimator]``.

A tracking scenario follows a moving target seen by a stereo camera instead
of a ``[reference]`` (the pipeline is :mod:`armtrack.experiments.tracking`)::

    [target]
    type = "figure8"           # armtrack.trajectory.TARGETS
    offset = [0.0, 0.0, 0.15]  # tool point = target + offset, m

    [camera]
    fps = 30.0
    sigma_px = 0.5
    latency_frames = 2

    [estimator]
    type = "gspf"              # armtrack.estimation.ESTIMATORS, or "raw" (triangulation only)
    q = 0.02
    options = { n_components = 4, n_samples = 250 }

The estimator is checked against the camera here, before anything runs: the
filter the run would build is built (an estimator that cannot use stereo
pixels, e.g. the linear ``kf``, or an option its family does not take, is a
one-line error at ``estimator.type`` / ``estimator.options``).
"""

from __future__ import annotations

import copy

import numpy as np

from armtrack.errors import InputError
from armtrack.experiments.schema_checks import Checker, check_numbers, freeze, init_fields
from armtrack.experiments.spec import CameraSpec, EstimatorSpec, TargetSpec, names, toml_default

__all__ = ["parse_tracking", "ESTIMATOR_OPTIONS", "estimator_options"]

#: Estimator options a scenario may set: name -> (kind, lower bound).  A family takes the ones
#: among its Params fields (:func:`estimator_options`).
ESTIMATOR_OPTIONS = {
    "n_particles": ("integer", 1),
    "n_components": ("integer", 1),
    "n_samples": ("integer", 2),         # a covariance needs at least two
    "ess_threshold": ("fraction", 0),
    "resampler": ("resampler", None),
    "q_cv": ("number", 0.0),             # imm, rbpf: the CV mode's density (m^2/s^3)
    "p_switch": ("fraction", 0),         # imm, rbpf: switching probability per frame
    "scale_classes": ("integer", 1),     # rbpf: classes of the Student-t scale mixture per camera
}



def estimator_options(kind: str) -> tuple:
    """The options of :data:`ESTIMATOR_OPTIONS` that estimator ``kind`` takes (none for ``raw``)."""
    import dataclasses

    from armtrack.estimation import ESTIMATORS
    if kind not in ESTIMATORS:
        return ()
    from armtrack.experiments.tracking_spec import IMM_OPTIONS, MODE_ESTIMATORS
    # the mode trackers' own options (their CV mode and switching) beyond the family's Params fields
    fields = {f.name for f in dataclasses.fields(ESTIMATORS[kind].Params)} | (
        set(IMM_OPTIONS) if kind in MODE_ESTIMATORS else set())
    return tuple(k for k in ESTIMATOR_OPTIONS if k in fields)


def _keys(cls) -> set:
    import dataclasses
    return {f.name for f in dataclasses.fields(cls)}


def parse_tracking(V: Checker, d: dict, robot) -> dict:
    """``target``, ``camera`` and ``estimator`` of a vision-tracking scenario (keyword arguments of
    :class:`~armtrack.experiments.spec.ScenarioSpec`)."""
    from armtrack import trajectory as TR
    tg = V.table(d["target"], "target", _keys(TargetSpec), required=("type",))
    ttype = V.string(tg["type"], "target.type")
    if ttype not in TR.TARGETS:
        raise V.err("target.type", f"unknown target {ttype!r} (expected one of: {', '.join(names('target'))})")
    tparams = V.table(tg.get("params", {}), "target.params", init_fields(TR.TARGETS[ttype]))
    for k, v in tparams.items():
        check_numbers(V, v, f"target.params.{k}")
    try:
        tobj = TR.make_target(ttype, **copy.deepcopy(tparams))
        if hasattr(tobj, "sample"):
            p0 = np.asarray(tobj.sample(np.array([0.0])).p)
            if p0.shape[-1] != 3 or p0.ndim != 2:
                raise InputError(f"expected an unbatched 3-D target, got shape {p0.shape}")
    except InputError as e:
        raise V.err("target.params", e.detail) from None
    except (TypeError, ValueError) as e:
        raise V.err("target.params", str(e)) from None
    target = TargetSpec(type=ttype, params=freeze(tparams),
                        offset=tuple(V.vec(tg.get("offset", list(toml_default(TargetSpec, "offset"))),
                                           "target.offset", 3)))
    cm = V.table(d.get("camera", {}), "camera", _keys(CameraSpec))
    C = lambda k: cm.get(k, toml_default(CameraSpec, k))   # noqa: E731
    camera = CameraSpec(
        fps=V.at_least(V.num(C("fps"), "camera.fps", lo=0, lo_open=True, hi=1000.0), "camera.fps",
                       0.1, "frames per second"),
        baseline=V.at_least(V.num(C("baseline"), "camera.baseline", lo=0, lo_open=True, hi=10.0),
                            "camera.baseline", 1e-3, "m: the cameras must be apart"),
        sigma_px=V.num(C("sigma_px"), "camera.sigma_px", lo=0),
        latency_frames=V.num(C("latency_frames"), "camera.latency_frames", lo=0, hi=1000, integer=True),
        p_drop=V.num(C("p_drop"), "camera.p_drop", lo=0, hi=1),
        p_outlier=V.num(C("p_outlier"), "camera.p_outlier", lo=0, hi=1),
        quantize=V.boolean(C("quantize"), "camera.quantize"),
        noise=V.choice(C("noise"), "camera.noise", ("gaussian", "student_t")),
        nu=V.num(C("nu"), "camera.nu", lo=0, lo_open=True),
        p_mismatch=V.num(C("p_mismatch"), "camera.p_mismatch", lo=0, hi=1),
        mismatch_px=_mismatch(V, C("mismatch_px")),
        occlusion_rate=V.num(C("occlusion_rate"), "camera.occlusion_rate", lo=0),
        occlusion_s=V.num(C("occlusion_s"), "camera.occlusion_s", lo=0, lo_open=True),
    )
    es = V.table(d.get("estimator", {}), "estimator", _keys(EstimatorSpec))
    E = lambda k: es.get(k, toml_default(EstimatorSpec, k))   # noqa: E731
    est = {"type": V.choice(E("type"), "estimator.type", names("estimator")),
           "motion": V.choice(E("motion"), "estimator.motion", names("motion")),
           "q": V.num(E("q"), "estimator.q", lo=0),
           "tau": V.num(E("tau"), "estimator.tau", lo=0, lo_open=True),
           "feedforward": V.choice(E("feedforward"), "estimator.feedforward", ("vel", "acc")),
           "blend": V.boolean(E("blend"), "estimator.blend"),
           "initiation": V.choice(E("initiation"), "estimator.initiation", ("two_point", "single")),
           "max_coast_s": V.num(E("max_coast_s"), "estimator.max_coast_s", lo=0, lo_open=True),
           "gate": V.boolean(E("gate"), "estimator.gate"),
           "max_misses": V.num(E("max_misses"), "estimator.max_misses", lo=0, hi=1000, integer=True),
           "predict": V.boolean(E("predict"), "estimator.predict"),
           "extra_delay_s": V.num(E("extra_delay_s"), "estimator.extra_delay_s", lo=0, hi=10.0),
           "robust": V.choice(E("robust"), "estimator.robust", names("robust"))}
    opts = V.table(es.get("options", {}), "estimator.options", set(ESTIMATOR_OPTIONS))
    options = {}
    for k, v in opts.items():
        kind, lo = ESTIMATOR_OPTIONS[k]
        if kind == "resampler":
            options[k] = V.choice(v, f"estimator.options.{k}", names("resampler"))
        elif kind == "fraction":
            options[k] = V.num(v, f"estimator.options.{k}", lo=0, hi=1)
        elif kind == "number":
            options[k] = V.num(v, f"estimator.options.{k}", lo=lo, hi=1_000_000)
        else:
            options[k] = V.num(v, f"estimator.options.{k}", lo=lo, hi=1_000_000, integer=True)
    estimator = EstimatorSpec(**est, options=freeze(options))
    _check_estimator(V, estimator, camera)
    return {"target": target, "camera": camera, "estimator": estimator}


def _mismatch(V, v):
    lo, hi = V.vec(list(v), "camera.mismatch_px", 2)
    if not (0 <= lo <= hi):
        raise V.err("camera.mismatch_px", f"expected 0 <= lo <= hi px, got [{lo:g}, {hi:g}]")
    return (float(lo), float(hi))


def tracker_spec(es: EstimatorSpec):
    """The :class:`~armtrack.experiments.tracking_spec.TrackerSpec` of an ``[estimator]`` table."""
    from armtrack.experiments.schema_checks import thaw
    from armtrack.experiments.tracking_spec import TrackerSpec
    return TrackerSpec(name=es.type, estimator=es.type, motion=es.motion, q=es.q, tau=es.tau,
                       feedforward=es.feedforward, blend=es.blend, initiation=es.initiation,
                       max_coast_s=es.max_coast_s, gate=es.gate, max_misses=es.max_misses, predict=es.predict,
                       extra_delay_s=es.extra_delay_s, robust=es.robust, options=thaw(es.options))


def _check_estimator(V, es: EstimatorSpec, cam: CameraSpec) -> None:
    """Build the filter the run would build (nothing runs): its errors belong to this file."""
    if es.type == "raw":
        return
    from armtrack.experiments.tracking_vision import check_tracker
    from armtrack.sensing import stereo_rig

    spec = tracker_spec(es)
    try:
        check_tracker(spec, stereo_rig(baseline=cam.baseline, frame_rate=cam.fps), max(cam.sigma_px, 0.05))
    except InputError as e:
        where = "estimator.options" if es.options and "option" in e.detail else "estimator.type"
        raise V.err(where, e.detail) from None
