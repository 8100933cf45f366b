"""The detector model's bytes on every dask worker (imported only where dask runs: it imports distributed).

A worker plugin, not scattered data or a task's result: dask installs a plugin on every worker, also on
one that restarts or joins late, and a task needs no data dependency for it, so the scheduler places
chunks on any worker (a task's result pulled every chunk onto the worker holding it; scattered data was
lost with its last holder, and with it every chunk still to run).
"""

from __future__ import annotations

from distributed import get_worker
from distributed.diagnostics.plugin import WorkerPlugin


def plugin_name(digest: str) -> str:
    return f"geosigns-model-{digest[:16]}"


class ModelBytes(WorkerPlugin):
    """The model file's bytes, under :func:`plugin_name` of their SHA-256."""

    def __init__(self, digest: str, data: bytes) -> None:
        self.digest, self.data = digest, data
        self.name = plugin_name(digest)


def model_bytes(digest: str) -> bytes:
    """In a dask task: the bytes of the model this run registered."""
    plugin = get_worker().plugins[plugin_name(digest)]
    assert isinstance(plugin, ModelBytes)
    return plugin.data
