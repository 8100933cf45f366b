"""geosigns: map the traffic signs that matter to cyclists from phone-recorded rides.

Importing the package is cheap on purpose (no torch, no geopandas): the CLI starts fast and
stages import their heavy dependencies lazily.
"""

__version__ = "0.1.0"
