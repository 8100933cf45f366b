"""Detection on a real dask cluster: a ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1.

Where the test runs as root with ``unshare``, the workers run in their own mount namespace with the test's
temporary folder (the tour, the model, the outputs) hidden under an empty tmpfs: they must do with the
bytes they are sent.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner
from distributed import Client
from pipeline_fixtures import Run

import geosigns.cluster as cluster
import geosigns.stages as stages
from geosigns.cli import cli
from geosigns.pipeline import process

OUTPUTS = ["detections.csv", "signs.geojson", "observations.geojson", "signs.osm"]
START_TIMEOUT_S = 60.0


@dataclass
class DaskProcesses:
    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]]
    hidden: bool  # the workers cannot see the test's files


def _can_hide(folder: Path) -> bool:
    if os.name != "posix" or os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    probe = ["unshare", "-m", "sh", "-c", f"mount -t tmpfs none {folder} && test ! -e {folder}/sim*"]
    return subprocess.run(probe, capture_output=True, timeout=10).returncode == 0


def _start(command: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with log.open("wb") as fh:
        return subprocess.Popen(command, stdout=fh, stderr=subprocess.STDOUT, env=env, cwd="/")


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=3)  # a worker may linger saying goodbye to the scheduler
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def dask_processes(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaskProcesses]:
    """One cluster for the module: a cold worker spends most of a test importing torch and sklearn.

    The test that kills a worker comes last."""
    base = tmp_path_factory.getbasetemp()
    logs = tmp_path_factory.mktemp("dask-logs")  # opened here, so writable by workers that cannot see it
    scheduler_file = logs / "scheduler.json"
    command = [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0"]
    command += ["--no-dashboard", "--scheduler-file", str(scheduler_file)]
    scheduler = _start(command, logs / "scheduler.log")
    procs = [scheduler]
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not scheduler_file.exists() or not scheduler_file.read_text().strip().endswith("}"):
            assert scheduler.poll() is None, (logs / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        hidden = _can_hide(base)
        worker = [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1"]
        worker += ["--no-nanny", "--no-dashboard", "--host", "127.0.0.1"]
        if hidden:  # exec: the Popen's pid is the worker's, so killing it kills the worker
            worker = ["unshare", "-m", "sh", "-c", f'mount -t tmpfs none {base} && exec "$@"', "sh", *worker]
        workers = [_start([*worker, "--name", f"w{i}"], logs / f"worker-{i}.log") for i in range(2)]
        procs += workers
        with Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield DaskProcesses(address, scheduler, workers, hidden)
        for i in range(2):  # kept for a failing test's report
            print((logs / f"worker-{i}.log").read_text()[-2000:])
    finally:
        _stop(procs[::-1])


def _same_outputs(ours: Path, theirs: Path) -> None:
    for name in OUTPUTS:
        assert (ours / name).read_bytes() == (theirs / name).read_bytes(), name


def test_an_unreachable_scheduler_is_a_one_line_error(
    first_run: Run, model_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as sock:  # a free port nothing listens on
        sock.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"
    out = tmp_path / "out"
    args = [
        "process",
        str(first_run.tour),
        "--model",
        str(model_path),
        "-o",
        str(out),
        "--scheduler",
        address,
    ]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 1 and result.stdout == ""
    assert result.stderr.startswith(f"Error: cannot reach the dask scheduler at {address}")
    assert "dask scheduler" in result.stderr and result.stderr.count("\n") == 1
    assert not (out / "detections.csv").exists()


def test_a_scheduler_s_workers_give_the_same_outputs_byte_for_byte(
    dask_processes: DaskProcesses,
    first_run: Run,
    model_path: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(stages, "DETECT_CHUNK_FRAMES", 1)  # many tasks, so both workers get some
    out = tmp_path / "out"
    result = process([first_run.tour], out, model_path=model_path, scheduler=dask_processes.address)
    _same_outputs(out, first_run.out)
    detect = result.tours["ride"]["detect"]
    assert detect["scheduler"] == dask_processes.address and detect["devices"] == ["cpu"]
    assert detect["frames_per_s"] > 0
    with Client(dask_processes.address, timeout=10) as client:
        loads = client.run(cluster.worker_model_loads)
    assert sorted(loads.values()) == [1, 1]  # once per worker process, not once per task


def test_the_only_worker_of_a_local_cluster_may_die_and_be_replaced(first_run: Run, model_path: Path) -> None:
    """`--workers 1`: the model's bytes had been scattered, which dask cannot recompute, so when the one
    worker died every chunk was cancelled ("lost the dask scheduler"); now its nanny's new worker gets
    them again and the run goes on."""
    from geosigns.config import DetectConfig
    from geosigns.stages import ModelSource

    model = ModelSource(model_path, "cpu")
    names = sorted(p.name for p in (first_run.tour / "images").iterdir())[:12]
    chunks = [names[i : i + 2] for i in range(0, len(names), 2)]
    runner = cluster.DetectRunner(lambda: model.model, model.file, workers=1, device="cpu")
    recorded = []
    with runner:
        for i, (chunk, _) in enumerate(runner.run(first_run.tour / "images", chunks, DetectConfig())):
            recorded.append(chunk)
            if i == 0:
                assert runner._client is not None
                for pid in runner._client.run(os.getpid).values():
                    os.kill(pid, signal.SIGKILL)
    assert sorted(recorded) == sorted(chunks)


def test_a_worker_killed_mid_run_loses_and_duplicates_nothing(
    dask_processes: DaskProcesses,
    first_run: Run,
    model_path: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(stages, "DETECT_CHUNK_FRAMES", 1)
    victim = dask_processes.workers[0]
    reads: list[list[str]] = []
    busy: list[int] = []
    read = cluster.read_frames
    watcher = Client(dask_processes.address, timeout=10)
    workers = watcher.scheduler_info()["workers"]
    victim_address = next(address for address, w in workers.items() if w["name"] == "w0")

    def read_then_kill(images_dir: Path, names: list[str]) -> list[cluster.Frame]:
        reads.append(list(names))
        if len(reads) == 5:  # 4 chunks go out at once; the 5th is read when the first result is in
            deadline = time.monotonic() + 5
            while not busy and time.monotonic() < deadline:  # kill it while it detects a chunk
                busy.extend(watcher.processing([victim_address]).get(victim_address, ()))
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=10)
        return read(images_dir, names)

    monkeypatch.setattr(cluster, "read_frames", read_then_kill)
    out = tmp_path / "out"
    try:
        result = process([first_run.tour], out, model_path=model_path, scheduler=dask_processes.address)
    finally:
        watcher.close()
    kept = result.tours["ride"]["filter"]["kept"]
    assert victim.returncode == -signal.SIGKILL and len(reads) == kept > 5 and busy
    _same_outputs(out, first_run.out)
    assert result.tours["ride"]["detect"]["frames"] == kept
