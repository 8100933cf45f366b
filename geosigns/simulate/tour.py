"""Former home of the simulator, kept so that older imports work: import from ``geosigns.simulate``.

The code now lives in ``scene`` (posts, panels, scenery), ``render`` (camera, frames, true boxes),
``sensors`` (GPS, IMU) and ``writer`` (``simulate_tour``). Remove this module once nothing imports it
(``geosigns/train/default_model.py`` still did).
"""

from geosigns.simulate.sensors import simulate_gps, simulate_imu
from geosigns.simulate.writer import SimulationConfig, SimulationResult, simulate_tour

__all__ = ["SimulationConfig", "SimulationResult", "simulate_gps", "simulate_imu", "simulate_tour"]
