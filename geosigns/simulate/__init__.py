"""Simulated tours with known truth: for tests, benchmarks, ``sample_tours/`` and training scenes.

A route (``trajectory``) gets sign posts (``tour``: from the catalogue, or Mapillary positions), frames
rendered by a pinhole camera (``drawings`` for the sign faces), GPS and IMU with realistic errors, and is
written in the canonical tour format with a ``ground_truth.geojson``.
"""

from geosigns.simulate.tour import SimulationConfig, SimulationResult, simulate_tour

__all__ = ["SimulationConfig", "SimulationResult", "simulate_tour"]
