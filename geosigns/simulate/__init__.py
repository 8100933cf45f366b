"""Simulated tours with known truth: for tests, benchmarks, ``sample_tours/`` and training scenes.

A route (``trajectory``) gets sign posts from the catalogue passed in (``scene``: along the route, or
at Mapillary positions), whose faces come from the catalogue entries (``drawings``: the project's
drawing, else the entry's template image, else a generic face from its shape and colours); frames are
rendered by a pinhole camera with the exact boxes (``render``), GPS and IMU get realistic errors
(``sensors``), and ``writer`` writes it all in the canonical tour format with a ``ground_truth.geojson``.
"""

from geosigns.simulate.writer import (
    SIZE_CLASS_MIX,
    SimulationConfig,
    SimulationResult,
    simulate_tour,
    simulation_record,
)

__all__ = ["SIZE_CLASS_MIX", "SimulationConfig", "SimulationResult", "simulate_tour", "simulation_record"]
