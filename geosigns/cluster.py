"""Where detection runs: in this process, on a local dask cluster (``--workers N``), or on a running dask
scheduler (``--scheduler ADDRESS``).

In this process the next chunk's JPEGs are read and decoded in a background thread while the current chunk
is detected. On dask, workers need geosigns installed but neither the tour nor the model file: each task
carries its frames' JPEG bytes (read here), and the model file's bytes are broadcast once per run and
loaded once per worker process (cached by content hash and device). Only this process records results,
one chunk per finished future, so a chunk that dask reruns after its worker died is still recorded once.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from geosigns.config import DetectConfig
from geosigns.errors import DatasetError, GeosignsError
from geosigns.records import DETECTION_COLUMNS

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster

    from geosigns.detect import DetectorModel

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 5.0  # an unreachable scheduler is reported after this long
WORKER_WAIT_S = 60.0  # a scheduler without workers is reported after this long
WORKER_MODEL_CACHE = 2  # models kept loaded per worker process (a long-lived cluster sees several)

Frame = tuple[str, bytes | None]
"""A frame as shipped to a worker: its name (relative to images/) and its file's bytes (None: unreadable)."""
Decoded = tuple[str, np.ndarray | None]
"""A frame decoded to uint8 RGB (None: not an image)."""


class ClusterError(GeosignsError):
    """The dask scheduler or its workers failed: a problem of the whole run, not of one tour."""


@dataclass(frozen=True)
class ChunkResult:
    """The boxes of one chunk of frames (DETECTION_COLUMNS, file relative to images/)."""

    boxes: pd.DataFrame
    unreadable: list[str]  # frames whose bytes did not decode
    device: str  # where the network ran


# --- frames ----------------------------------------------------------------------------------------


def read_frames(images_dir: Path, names: Sequence[str]) -> list[Frame]:
    """The frames' file bytes, read here so that workers never need the tour folder."""
    frames: list[Frame] = []
    for name in names:
        try:
            data: bytes | None = (images_dir / name).read_bytes()
        except OSError:
            data = None  # reported like an undecodable file
        frames.append((name, data))
    return frames


def decode_frames(frames: Sequence[Frame]) -> list[Decoded]:
    from geosigns.images import decode_image

    decoded: list[Decoded] = []
    for name, data in frames:
        try:
            decoded.append((name, decode_image(data, name)))
        except DatasetError:
            decoded.append((name, None))
    return decoded


def detect_decoded(model: DetectorModel, frames: Sequence[Decoded], cfg: DetectConfig) -> ChunkResult:
    """Boxes of decoded frames; frames that did not decode are listed, not detected."""
    from geosigns.detect.detector import detect_image

    rows = []
    for name, image in frames:
        if image is None:
            continue
        boxes = detect_image(model, image, cfg)
        for (x1, y1, x2, y2), score, code in zip(boxes.xyxy, boxes.scores, boxes.labels, strict=True):
            rows.append((name, code, float(score), float(x1), float(y1), float(x2), float(y2)))
    return ChunkResult(
        pd.DataFrame(rows, columns=list(DETECTION_COLUMNS)),
        [name for name, image in frames if image is None],
        str(model.device),
    )


# --- on a dask worker ------------------------------------------------------------------------------

_WORKER_MODELS: OrderedDict[tuple[str, str], DetectorModel] = OrderedDict()
_WORKER_LOCK = threading.Lock()
_WORKER_LOADS = 0


def detect_in_worker(digest: str, device: str, frames: list[Frame], cfg: DetectConfig) -> ChunkResult:
    """A dask task: decode the shipped JPEG bytes and detect with the worker's cached model (its bytes
    from the run's worker plugin, geosigns.dask_model)."""
    from geosigns.dask_model import model_bytes

    return detect_decoded(_worker_model(digest, model_bytes(digest), device), decode_frames(frames), cfg)


def worker_model_loads() -> int:
    """How often this process loaded a model (for ``client.run``: once per model and worker process)."""
    return _WORKER_LOADS


def _worker_model(digest: str, model_bytes: bytes, device: str) -> DetectorModel:
    global _WORKER_LOADS
    key = (digest, device)
    with _WORKER_LOCK:  # a worker with several threads loads a model once, not once per thread
        if key not in _WORKER_MODELS:
            import torch

            from geosigns.detect import load_model
            from geosigns.detect.model import MODEL_FILE

            torch.set_num_threads(1)  # one worker process per core: torch must not oversubscribe
            with tempfile.TemporaryDirectory(prefix="geosigns-model-") as tmp:
                path = Path(tmp) / MODEL_FILE
                path.write_bytes(model_bytes)
                _WORKER_MODELS[key] = load_model(path, device)
            _WORKER_LOADS += 1
            while len(_WORKER_MODELS) > WORKER_MODEL_CACHE:
                _WORKER_MODELS.popitem(last=False)
        _WORKER_MODELS.move_to_end(key)
        return _WORKER_MODELS[key]


# --- the runner ------------------------------------------------------------------------------------


class DetectRunner:
    """Runs the chunks of every tour of one ``process`` call; a cluster is started or reached on first use.

    ``local_model`` loads the model in this process (in-process detection, and to fail early on a bad
    model); ``model_file`` is the file whose bytes the workers get.
    """

    def __init__(
        self,
        local_model: Callable[[], DetectorModel],
        model_file: Path,
        *,
        workers: int = 0,
        scheduler: str | None = None,
        device: str = "auto",
    ) -> None:
        if workers and scheduler:
            raise GeosignsError("--workers and --scheduler exclude each other; pass one of them")
        self.local_model, self.model_file = local_model, model_file
        self.workers, self.scheduler, self.device = workers, scheduler, device
        self._client: Client | None = None
        self._cluster: LocalCluster | None = None
        self._model: str | None = None  # the SHA-256 of the model whose bytes the workers hold

    @property
    def distributed(self) -> bool:
        return bool(self.workers or self.scheduler)

    def run(
        self, images_dir: Path, chunks: Sequence[list[str]], cfg: DetectConfig
    ) -> Iterator[tuple[list[str], ChunkResult]]:
        """Yield (chunk, its result) as chunks finish: in order here, in completion order on dask."""
        if not chunks:
            return
        if self.distributed:
            yield from self._run_on_dask(images_dir, chunks, cfg)
        else:
            yield from self._run_here(images_dir, chunks, cfg)

    def close(self) -> None:
        self._model = None
        if self._client is not None:
            with contextlib.suppress(Exception):  # a scheduler already gone has nothing to release
                self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self) -> DetectRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # in this process: decode chunk i + 1 while chunk i is detected
    def _run_here(
        self, images_dir: Path, chunks: Sequence[list[str]], cfg: DetectConfig
    ) -> Iterator[tuple[list[str], ChunkResult]]:
        model = self.local_model()

        def load(names: list[str]) -> list[Decoded]:
            return decode_frames(read_frames(images_dir, names))

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="geosigns-decode") as pool:
            ahead = pool.submit(load, chunks[0])
            for i, chunk in enumerate(chunks):
                decoded = ahead.result()
                if i + 1 < len(chunks):
                    ahead = pool.submit(load, chunks[i + 1])
                yield chunk, detect_decoded(model, decoded, cfg)

    # on dask: a bounded window of tasks in flight, so the frames' bytes never pile up in memory
    def _run_on_dask(
        self, images_dir: Path, chunks: Sequence[list[str]], cfg: DetectConfig
    ) -> Iterator[tuple[list[str], ChunkResult]]:
        from distributed import KilledWorker, as_completed

        client = self._connect()
        assert self._model is not None
        digest = self._model
        todo = iter(chunks)
        in_flight: dict[Future, list[str]] = {}
        finished = as_completed()

        def submit_next() -> None:
            chunk = next(todo, None)
            if chunk is not None:
                frames = read_frames(images_dir, chunk)
                future = client.submit(detect_in_worker, digest, self.device, frames, cfg, pure=False)
                in_flight[future] = chunk
                finished.add(future)

        window = max(2, 2 * sum(client.nthreads().values()))
        for _ in range(window):
            submit_next()
        try:
            for future in finished:
                chunk = in_flight.pop(future)
                try:
                    result = future.result()
                except KilledWorker as exc:
                    raise ClusterError(
                        f"frames {chunk[0]}..{chunk[-1]} killed several dask workers in a row ({exc}); "
                        "check the workers' memory and logs, then rerun to resume"
                    ) from exc
                except GeosignsError as exc:  # e.g. the model or --device on a worker
                    raise ClusterError(f"on a dask worker: {exc}") from exc
                except (OSError, TimeoutError, CancelledError) as exc:
                    lost = "the dask scheduler" if client.status != "running" else "a dask task"
                    raise ClusterError(
                        f"lost {lost} at {self._address()} ({type(exc).__name__}: {exc}); "
                        "finished frames are cached: rerun to resume"
                    ) from exc
                except Exception as exc:  # a worker without torch, another geosigns version: every
                    # chunk would fail alike, so the run stops (not each tour as a bug)
                    raise ClusterError(
                        f"on a dask worker: {type(exc).__name__}: {exc}; check the workers' environment "
                        "(geosigns and torch installed, the same version as here)"
                    ) from exc
                submit_next()  # keep the workers busy while this chunk is recorded
                yield chunk, result
        finally:
            for future in in_flight:
                future.cancel()

    def _address(self) -> str:
        return self.scheduler or "the local cluster"

    def _connect(self) -> Client:
        if self._client is not None:
            return self._client
        from distributed import Client, LocalCluster

        # dask narrates its cluster's life on its own loggers; failed tasks still raise here, so show
        # that chatter only when geosigns itself is asked for debug output
        if not log.isEnabledFor(logging.DEBUG):
            logging.getLogger("distributed").setLevel(logging.ERROR)
        self.local_model()  # a missing or broken model fails here, before any work is sent
        if self.scheduler:
            try:
                self._client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ClusterError(
                    f"cannot reach the dask scheduler at {self.scheduler} within {CONNECT_TIMEOUT_S:g} s "
                    f"({exc}); start one with `dask scheduler` and workers with `dask worker "
                    f"{self.scheduler} --nthreads 1`, or fix --scheduler"
                ) from exc
            if not self._client.nthreads():
                log.warning("dask scheduler %s has no workers yet; waiting for one", self.scheduler)
                try:
                    self._client.wait_for_workers(1, timeout=WORKER_WAIT_S)
                except TimeoutError as exc:
                    raise ClusterError(
                        f"no dask worker joined the scheduler at {self.scheduler} within {WORKER_WAIT_S:g} s;"
                        f" start some with `dask worker {self.scheduler} --nthreads 1`"
                    ) from exc
        else:
            try:
                self._cluster = LocalCluster(
                    n_workers=self.workers, threads_per_worker=1, processes=True, dashboard_address=None
                )
                self._client = Client(self._cluster)
            except (OSError, RuntimeError, TimeoutError) as exc:  # the whole run's problem, not a tour's
                raise ClusterError(
                    f"could not start a local dask cluster of {self.workers} workers ({exc}); "
                    "run without --workers, or with fewer"
                ) from exc
        data = self.model_file.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        from geosigns.dask_model import ModelBytes

        # on every worker, also one that restarts or joins later (geosigns.dask_model says why a plugin)
        self._client.register_plugin(ModelBytes(digest, data))
        self._model = digest
        log.info("detect: model %s (%s) sent to the dask workers", self.model_file, digest[:12])
        return self._client
