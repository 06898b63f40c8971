"""Scenario files (compatibility module): the names that lived here, from where they live now.

=====================================  ==========================================
:mod:`armtrack.experiments.spec`       the typed scenario (:class:`ScenarioSpec`)
:mod:`armtrack.experiments.schema`     TOML -> ScenarioSpec with one-line errors
:mod:`armtrack.experiments.build`      ScenarioSpec -> simulator inputs
:mod:`armtrack.experiments.metrics`    metrics, and the sweep entry points
:mod:`armtrack.experiments.run`        ``armtrack run`` (:func:`run_scenario`)
=====================================  ==========================================

``"armtrack.experiments.scenario:run_metrics"`` remains a valid sweep
``func`` (it is :func:`armtrack.experiments.metrics.run_metrics`).
"""

from __future__ import annotations

from armtrack.experiments.build import Scenario, build, simulate_kwargs, simulate_scenario
from armtrack.experiments.metrics import (error_series, metrics_of, metrics_per_episode, run_metrics,
                                          run_metrics_batch)
from armtrack.experiments.run import run_scenario
from armtrack.experiments.schema import (MAX_ABS, MAX_DURATION, MAX_STEPS, as_spec, load_scenario,
                                         load_scenario_dict, parse_scenario, resolve_model, scenario_to_toml,
                                         validate_scenario)
from armtrack.experiments.spec import ScenarioSpec

__all__ = ["load_scenario_dict", "load_scenario", "parse_scenario", "validate_scenario", "as_spec", "build",
           "run_metrics", "run_metrics_batch", "run_scenario", "simulate_scenario", "simulate_kwargs",
           "metrics_of", "metrics_per_episode", "error_series", "scenario_to_toml", "Scenario", "ScenarioSpec",
           "MAX_DURATION", "MAX_STEPS", "MAX_ABS", "resolve_model"]
