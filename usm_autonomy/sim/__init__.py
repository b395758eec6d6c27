"""Built-in simulator: procedural worlds, the kinematic USM, sensor models and rendering.

Importing the package registers the ``scenario`` config kind (``usm_autonomy.sim.scenarios``).
Entry points: ``SimEngine`` (pure core), ``SimulatorNode``/``sim_nodes`` (daemon),
``export_scenario`` (datasets) and ``usm_autonomy.sim.cli`` (``usm-autonomy sim``).
"""

from __future__ import annotations

from usm_autonomy.sim.scenarios import ScenarioFile, list_scenarios, load_scenario

__all__ = ["ScenarioFile", "list_scenarios", "load_scenario"]
