"""The scenario schema: typed and frozen, defaults and valid names from the code and the registries,
gains declared by the controllers, and ``armtrack schema`` in step with the README."""

from __future__ import annotations

import copy
import dataclasses
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest

from armtrack.errors import InputError
from armtrack.experiments import spec as S
from armtrack.experiments.schema import load_scenario, parse_scenario, validate_scenario

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
BEGIN, END = "<!-- armtrack schema --format markdown: begin -->\n", "<!-- armtrack schema --format markdown: end -->"

BASE = {"name": "t", "duration": 0.2, "robot": {"model": "planar2"},
        "reference": {"type": "circle", "params": {"center": [1.0, 0.5], "radius": 0.3}},
        "controller": {"type": "pd", "params": {"Kp": [50.0, 50.0]}}}
TRACK = {"name": "track", "duration": 0.2, "dt": 0.002, "robot": {"model": "aubo_i5"}, "target": {"type": "figure8"},
         "controller": {"type": "computed_torque", "params": {"Kp": 400.0, "Kd": 40.0}}}


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=ROOT, env={**os.environ, "COLUMNS": "160"})


def test_readme_schema_tables_are_armtrack_schema_output():
    r = _cli("schema", "--format", "markdown")
    assert r.returncode == 0, r.stderr
    text = README.read_text("utf-8")
    assert BEGIN in text and END in text
    shown = text.split(BEGIN, 1)[1].split(END, 1)[0]
    if shown != r.stdout and os.environ.get("ARMTRACK_UPDATE_README"):
        README.write_text(text.replace(BEGIN + shown + END, BEGIN + r.stdout + END), "utf-8")
        shown = r.stdout
    assert shown == r.stdout, ("README.md's schema tables differ from `armtrack schema --format markdown`; "
                               "regenerate them: ARMTRACK_UPDATE_README=1 pytest tests/experiments/test_schema.py")


def test_armtrack_schema_lists_every_registered_name():
    from armtrack import trajectory as TR
    from armtrack.control.base import registered_controllers
    from armtrack.estimation import ESTIMATORS, RESAMPLERS
    from armtrack.sim import DISTURBANCES, INTEGRATORS, PLANTS

    r = _cli("schema")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    md = _cli("schema", "--format", "markdown").stdout
    for reg in (registered_controllers(), ESTIMATORS, RESAMPLERS, DISTURBANCES, INTEGRATORS, PLANTS,
                TR.REFERENCES, TR.TARGETS):
        for name in reg:
            assert re.search(rf"\b{re.escape(name)}\b", md), name
            assert name in r.stdout, name
    assert "kf" in md.split("| estimator.type |")[1].splitlines()[0]


def test_documented_defaults_are_the_ones_a_file_gets():
    """Every default the schema prints is what parsing fills in (one source: the spec's metadata)."""
    sc = parse_scenario(BASE)
    tr = parse_scenario(TRACK)
    kin = parse_scenario({**BASE, "plant": {"type": "kinematic"},
                          "controller": {"type": "task_pd_clik", "params": {"Kp": 10.0}}})
    where = [(sc, ("seed", "dt", "episodes")), (sc.robot, ("payload",)),
             (sc.plant, ("type", "integrator", "friction", "saturate")),
             (kin.plant, ("command", "order", "time_constant", "wn", "zeta")), (sc.reference, ("space",)),
             (tr.target, ("offset",)), (tr.camera, None), (tr.estimator, None), (sc.controller, ("model_scale",)),
             (sc.metrics, ("threshold",)), (sc.output, ("log_every",))]
    checked = set()
    for obj, names in where:
        for f in dataclasses.fields(obj):
            if not f.compare:                    # file, robot_model: not TOML fields
                continue
            d = f.metadata["toml"]
            if (names is None or f.name in names) and not isinstance(d, S.FrozenMap):
                assert getattr(obj, f.name) == d, (type(obj).__name__, f.name, getattr(obj, f.name), d)
                checked.add((type(obj), f.name))
    # ... and that is every field with a value as its default.
    with_value = {(cls, f.name) for _, cls in S.SECTIONS for f in dataclasses.fields(cls) if f.compare
                  and f.metadata["toml"] not in (S.REQUIRED, S.ABSENT) and f.metadata["type"] not in
                  ("table", "by type", "array of tables") and f.name != "name"}
    assert checked == with_value, with_value ^ checked
    assert sc.name == "t" and parse_scenario({k: v for k, v in BASE.items() if k != "name"}).name == "scenario"


def test_the_spec_is_frozen_typed_and_round_trips(tmp_path):
    f = tmp_path / "s.toml"
    import tomli_w
    f.write_text(tomli_w.dumps({**BASE, "disturbances": [{"type": "payload_step", "t": 0.1, "mass": 0.5}]}))
    sc = load_scenario(f)
    assert isinstance(sc.plant, S.PlantSpec) and sc.plant.friction is True and sc.plant.command is None
    assert sc.robot_model is not None and sc.robot_model.n == 2 and sc.file == str(f)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.dt = 1.0
    with pytest.raises(TypeError):
        sc.controller.params["Kp"] = 1.0
    assert sc.controller.params["Kp"] == (50.0, 50.0) and sc.disturbances[0].values["mass"] == 0.5
    d = sc.to_dict()
    assert d == validate_scenario(d) and parse_scenario(d) == sc
    assert d["controller"]["params"]["Kp"] == [50.0, 50.0] and d["reference"]["params"]["center"] == [1.0, 0.5]
    assert pickle.loads(pickle.dumps(sc)) == sc


@pytest.mark.parametrize("path,value,where,names", [
    ("plant.integrator", "rk5", "plant.integrator", "INTEGRATORS"),
    ("plant.type", "soft", "plant.type", "PLANTS"),
    ("disturbances", [{"type": "wind"}], "disturbances[0].type", "DISTURBANCES"),
    ("controller.type", "lqr", "controller.type", "controllers"),
    ("reference.type", "spiral", "reference.type", "REFERENCES"),
])
def test_a_bad_name_lists_the_registry(path, value, where, names):
    from armtrack import trajectory as TR
    from armtrack.control.base import registered_controllers
    from armtrack.sim import DISTURBANCES, INTEGRATORS, PLANTS

    reg = {"INTEGRATORS": INTEGRATORS, "PLANTS": PLANTS, "DISTURBANCES": DISTURBANCES,
           "controllers": registered_controllers(), "REFERENCES": TR.REFERENCES}[names]
    d = copy.deepcopy(BASE)
    keys = path.split(".")
    cur = d
    for k in keys[:-1]:
        cur = cur.setdefault(k, {})
    cur[keys[-1]] = value
    with pytest.raises(InputError) as ei:
        parse_scenario(d, file="s.toml")
    msg = str(ei.value)
    assert f"s.toml: {where}:" in msg and all(n in msg for n in reg), msg


def test_tracking_estimators_come_from_the_registry_and_kf_is_a_clear_error():
    from armtrack.estimation import RESAMPLERS

    d = copy.deepcopy(TRACK)
    d["estimator"] = {"type": "sir", "options": {"n_particles": 50, "resampler": "bogus"}}
    with pytest.raises(InputError) as ei:
        parse_scenario(d, file="t.toml")
    assert "estimator.options.resampler" in str(ei.value) and all(n in str(ei.value) for n in RESAMPLERS)
    d["estimator"] = {"type": "kf"}                          # in the registry: accepted as a name ...
    with pytest.raises(InputError) as ei:                   # ... but it cannot use stereo pixels
        parse_scenario(d, file="t.toml")
    msg = str(ei.value)
    assert msg.startswith("t.toml: estimator.type: ") and "linear" in msg and "'ekf'" in msg and "'ukf'" in msg
    assert "\n" not in msg
    d["estimator"] = {"type": "ukf", "options": {"n_particles": 10}}    # an option the UKF does not take
    with pytest.raises(InputError, match=r"t\.toml: estimator\.options: bad options for estimator 'ukf'"):
        parse_scenario(d, file="t.toml")
    for kind in ("ekf", "ukf", "gspf", "raw"):
        d["estimator"] = {"type": kind}
        assert parse_scenario(d).estimator.type == kind


def _params(declared: bool):
    meta = {"gain": True} if declared else {}

    @dataclasses.dataclass(frozen=True)
    class P:
        Kp: object = dataclasses.field(default=10.0, metadata=meta)
        Kd: object = 2.0                        # typed like a gain, not declared one
        limit: float = 1.0
        flag: object = False
    return P


def test_gains_are_declared_and_guessed_only_when_none_is_declared():
    from armtrack.experiments.params import gain_fields, is_gain

    assert gain_fields(_params(True)) == ("Kp",)             # declared: exactly the marked fields
    assert gain_fields(_params(False)) == ("Kp", "Kd")       # none declared: object-typed numbers
    assert not is_gain(_params(True), "nope")


def test_only_gains_and_per_episode_disturbance_fields_are_batchable():
    from armtrack.control.base import get_controller
    from armtrack.experiments.build import batchable
    from armtrack.experiments.params import is_gain

    d = validate_scenario({**BASE, "controller": {"type": "pid", "params": {"Kp": 50.0}},
                           "disturbances": [{"type": "payload_step", "t": 0.1, "mass": 0.5},
                                            {"type": "torque_noise", "std": 0.1, "t_on": 0.0}]})
    P = get_controller("pid").Params
    for spec in (d, parse_scenario(d)):
        assert batchable(spec, "controller.params.Kp", [1.0, 2.0]) == is_gain(P, "Kp")
        assert not batchable(spec, "controller.params.i_limit", 1.0)          # a number, not a gain
        assert not batchable(spec, "controller.params.gravity_comp", True)
        assert batchable(spec, "disturbances[0].mass", 1.0) and not batchable(spec, "disturbances[0].t", 1.0)
        assert batchable(spec, "disturbances[1].std", [0.1, 0.2]) and not batchable(spec, "disturbances[1].t_on", 0.0)
        assert not batchable(spec, "disturbances[5].mass", 1.0) and not batchable(spec, "duration", 1.0)
