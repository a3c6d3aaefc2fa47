"""The inference worker: predict a trajectory from the latest observation window, off the I/O tick.

Two runners with one interface (``submit`` / ``poll``, neither ever blocks the tick):

- :class:`ThreadedInference`: a worker thread takes the request from a one-slot queue, runs
  ``predict`` and posts a timestamped result; exceptions are captured and posted as results
  with ``error`` set, for the safety layer. Used on the real-time clock.
- :class:`VirtualInference`: on the virtual clock, ``predict`` runs at once but its result only
  becomes visible once the simulated latency has passed on that clock (configured, set by the
  predictor as ``simulated_latency_s``, or the measured compute time), so late predictions are
  deterministic and testable without wall-clock sleeps.

:func:`make_inference_backend` loads a predictor; backends other than ``torch`` come later.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from exotraj.data.preprocess import PreprocessConfig
from exotraj.errors import ExotrajError
from exotraj.runtime.clock import Clock
from exotraj.runtime.slots import BoundedQueue
from exotraj.timing import Timing


@runtime_checkable
class PredictorLike(Protocol):
    timing: Timing
    feature_names: tuple[str, ...]

    def predict(self, obs: np.ndarray, nfe: int | None = None, noise: str = "zero") -> np.ndarray: ...


def make_inference_backend(model_path_or_run_dir, backend: str = "auto") -> PredictorLike:
    """A predictor for the run-time loop; ``exotraj_source = (path, backend that runs)``.

    - ``auto`` (the default): ONNX Runtime when it is installed (the fastest batch-1 backend here:
      a 120 s real-time replay had inference p99 8.05 ms with torch, 2.17 ms with ONNX Runtime),
      the run's model exported on first use and cached beside the checkpoint (``RUN_DIR/model.onnx``,
      re-exported when ``model.pt`` is newer) after a parity check against PyTorch; torch when
      ONNX Runtime is missing or the export or its parity check fails (``exotraj_backend_note``
      says why).
    - ``torch``: the model saved in RUN_DIR/model.pt (as :func:`exotraj.models.registry.load_predictor`),
      with its pre-processing attached as ``preprocess`` so the observation buffer builds inputs
      the way training did.
    - ``onnx``: ONNX Runtime, or an error.
    """
    if backend == "auto":
        from pathlib import Path

        note = None
        if Path(str(model_path_or_run_dir)).suffix == ".onnx":
            return make_inference_backend(model_path_or_run_dir, "onnx")
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            note = "onnxruntime not installed"
        if note is None:
            try:
                model = make_inference_backend(model_path_or_run_dir, "onnx")
                model.exotraj_backend_note = "auto: ONNX Runtime (export cached beside the checkpoint)"
                return model
            except ExotrajError as e:
                note = f"ONNX export or parity check failed: {e}"
        model = make_inference_backend(model_path_or_run_dir, "torch")
        model.exotraj_backend_note = f"auto: torch ({note})"
        return model
    if backend == "torch":
        try:
            from exotraj.models.registry import predictor_from_payload, read_payload
        except ModuleNotFoundError as e:
            raise ExotrajError(f"the torch backend needs exotraj.models.registry ({e})") from None
        payload = read_payload(model_path_or_run_dir)
        model = predictor_from_payload(payload, str(model_path_or_run_dir))
        if getattr(model, "preprocess", None) is None and isinstance(payload.get("preprocess"), dict):
            model.preprocess = PreprocessConfig.from_dict(payload["preprocess"])  # the observation's recipe
        model.exotraj_source = (str(model_path_or_run_dir), backend)  # to load it again in a worker process
        return model
    if backend == "onnx":
        from exotraj.deploy.ort_backend import load_backend

        model = load_backend(model_path_or_run_dir, backend)
        model.exotraj_source = (str(model_path_or_run_dir), backend)
        return model
    raise ExotrajError(f"backend {backend!r} not available (auto, torch, onnx)")


def preprocess_of(predictor) -> PreprocessConfig:
    """The predictor's pre-processing, saved with it (checkpoint or ONNX metadata).

    A model without its recipe is refused: defaults would silently feed it other inputs
    (another calibration, filter or feature order) than it was trained on.
    """
    cand = getattr(predictor, "preprocess", None)
    if cand is None:
        extra = getattr(predictor, "extra", None) or {}
        cand = extra.get("preprocess") if isinstance(extra, dict) else None
    if isinstance(cand, PreprocessConfig):
        return cand
    if isinstance(cand, dict):
        return PreprocessConfig.from_dict(cand)
    where = getattr(predictor, "exotraj_source", None) or getattr(predictor, "name", "the model")
    raise ExotrajError(f"{where}: no pre-processing recipe saved with the model (features, calibration, "
                       f"filters); re-train or re-export it with `exotraj train` / `exotraj export`")


def set_torch_threads(n: int | None) -> None:
    """torch intra-op threads, if torch is in use (a torch predictor has imported it; never import it here).

    On a 2-core machine the default (all cores) competes with the I/O tick and, measured here under
    load, made one batch-1 prediction 20x slower than one thread did."""
    torch = sys.modules.get("torch")
    if n is not None and torch is not None:
        try:
            torch.set_num_threads(n)
        except Exception:
            pass


@dataclass
class InferenceResult:
    req_id: int
    base_tick: int
    pred: np.ndarray | None  # [T_p, 4] float64
    submit_ns: int
    ready_ns: int
    compute_ns: int
    error: str | None = None


def _run_predict(predictor, obs: np.ndarray, nfe, noise) -> np.ndarray:
    out = predictor.predict(obs[None], nfe=nfe, noise=noise)
    out = np.asarray(out, dtype=np.float64)
    if out.ndim == 3:
        out = out[0]
    T_p = predictor.timing.pred_steps
    if out.shape != (T_p, 4):
        raise ExotrajError(f"predictor returned shape {out.shape}, expected ({T_p}, 4)")
    if not np.isfinite(out).all():
        raise ExotrajError("predictor returned non-finite values")
    return out


class VirtualInference:
    """Deterministic runner for the virtual clock."""

    def __init__(self, predictor: PredictorLike, clock: Clock, latency_s: float | None = None,
                 nfe: int | None = None, noise: str = "zero") -> None:
        self.predictor = predictor
        self.clock = clock
        self.latency_s = latency_s
        self.nfe, self.noise = nfe, noise
        self._pending: InferenceResult | None = None

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    @property
    def alive(self) -> bool:
        return True

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, req_id: int, base_tick: int, obs: np.ndarray) -> bool:
        if self._pending is not None:
            return False
        t_sub = self.clock.now_ns()
        w0 = time.perf_counter_ns()
        pred, err = None, None
        try:
            pred = _run_predict(self.predictor, obs, self.nfe, self.noise)
        except Exception as e:  # reported to the safety layer
            err = f"{type(e).__name__}: {e}"
        compute = time.perf_counter_ns() - w0
        lat = getattr(self.predictor, "simulated_latency_s", None)
        if lat is None:
            lat = self.latency_s
        lat_ns = compute if lat is None else (int(round(lat * 1e9)) if np.isfinite(lat) else 1 << 62)
        self._pending = InferenceResult(req_id, base_tick, pred, t_sub, t_sub + lat_ns, compute, err)
        return True

    def poll(self) -> InferenceResult | None:
        r = self._pending
        if r is not None and self.clock.now_ns() >= r.ready_ns:
            self._pending = None
            return r
        return None


class ThreadedInference:
    """Worker thread; the tick only ever does non-blocking queue operations."""

    def __init__(self, predictor: PredictorLike, clock: Clock, nfe: int | None = None, noise: str = "zero",
                 threads: int | None = None, cpus: set[int] | None = None) -> None:
        self.predictor = predictor
        self.clock = clock
        self.nfe, self.noise = nfe, noise
        self.threads = threads
        self.cpus = cpus
        self._req: BoundedQueue = BoundedQueue(1, drop="newest")
        self._out: BoundedQueue = BoundedQueue(4, drop="oldest")
        self._busy = False
        self._stop = False
        self._thread = threading.Thread(target=self._work, name="exotraj-inference", daemon=True)
        self.crash: str | None = None

    def start(self) -> None:
        set_torch_threads(self.threads)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop = True
        self._req._event.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() or not self._thread.ident

    @property
    def busy(self) -> bool:
        return self._busy

    def submit(self, req_id: int, base_tick: int, obs: np.ndarray) -> bool:
        if self._busy:
            return False
        self._busy = True
        return self._req.put_nowait((req_id, base_tick, obs, self.clock.now_ns()))

    def poll(self) -> InferenceResult | None:
        r = self._out.get_nowait()
        if r is not None:
            self._busy = False
        return r

    def _work(self) -> None:
        try:
            if self.cpus and hasattr(os, "sched_setaffinity"):
                try:
                    os.sched_setaffinity(0, self.cpus)  # this thread only (Linux)
                except OSError:
                    pass
            while not self._stop:
                item = self._req.get(timeout=0.1)
                if item is None:
                    continue
                req_id, base, obs, t_sub = item
                w0 = time.perf_counter_ns()
                pred, err = None, None
                try:
                    pred = _run_predict(self.predictor, obs, self.nfe, self.noise)
                except Exception as e:
                    err = f"{type(e).__name__}: {e}"
                done = self.clock.now_ns()
                self._out.put_nowait(InferenceResult(req_id, base, pred, t_sub, done,
                                                     time.perf_counter_ns() - w0, err))
        except BaseException as e:  # the worker itself died: the loop sees alive == False
            self.crash = f"{type(e).__name__}: {e}"
            raise


def _process_main(conn, spec, obs_name, obs_shape, pred_name, pred_shape, threads, cpus, nfe, noise) -> None:
    """The inference process: load the model, warm it up, then serve one request at a time."""
    from multiprocessing import shared_memory

    try:
        if cpus and hasattr(os, "sched_setaffinity"):
            try:
                os.sched_setaffinity(0, cpus)
            except OSError:
                pass
        predictor = make_inference_backend(*spec)
        set_torch_threads(threads)
        shm_o = shared_memory.SharedMemory(name=obs_name)
        shm_p = shared_memory.SharedMemory(name=pred_name)
        obs = np.ndarray(obs_shape, dtype=np.float32, buffer=shm_o.buf)
        pred_out = np.ndarray(pred_shape, dtype=np.float64, buffer=shm_p.buf)
        for _ in range(3):
            predictor.predict(np.zeros((1, *obs_shape), dtype=np.float32), nfe=nfe, noise=noise)
        conn.send(("ready", None))
    except Exception as e:
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            req_id, base = msg
            w0 = time.perf_counter_ns()
            err = None
            try:
                pred_out[:] = _run_predict(predictor, obs, nfe, noise)
            except Exception as e:
                err = f"{type(e).__name__}: {e}"
            conn.send((req_id, base, time.perf_counter_ns() - w0, err))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        del obs, pred_out
        shm_o.close()
        shm_p.close()


class ProcessInference:
    """Inference in a separate process (spawned), so the I/O tick never shares the interpreter
    lock with the model: the request and the result travel through shared memory, the signals
    through a pipe that the tick only polls. Needs a model that can be loaded again by path
    (``source`` = ``(run_dir, backend)``, set by :func:`make_inference_backend`)."""

    def __init__(self, predictor: PredictorLike, clock: Clock, source: tuple, nfe: int | None = None,
                 noise: str = "zero", threads: int | None = None, cpus: set[int] | None = None,
                 start_timeout_s: float = 120.0) -> None:
        import multiprocessing as mp
        from multiprocessing import shared_memory

        self.clock = clock
        self.timing = predictor.timing
        self.obs_shape = (predictor.timing.obs_steps, len(predictor.feature_names))
        self.pred_shape = (predictor.timing.pred_steps, 4)
        self._shm_o = shared_memory.SharedMemory(create=True, size=int(np.prod(self.obs_shape)) * 4)
        self._shm_p = shared_memory.SharedMemory(create=True, size=int(np.prod(self.pred_shape)) * 8)
        self._obs = np.ndarray(self.obs_shape, dtype=np.float32, buffer=self._shm_o.buf)
        self._pred = np.ndarray(self.pred_shape, dtype=np.float64, buffer=self._shm_p.buf)
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_process_main, name="exotraj-inference",
                                 args=(child, tuple(source), self._shm_o.name, self.obs_shape, self._shm_p.name,
                                       self.pred_shape, threads, cpus, nfe, noise), daemon=True)
        self.start_timeout_s = start_timeout_s
        self._busy = False
        self._submit_ns = 0
        self.crash: str | None = None

    def start(self) -> None:
        self._proc.start()
        if not self._conn.poll(self.start_timeout_s):
            self.stop()
            raise ExotrajError(f"inference process did not start within {self.start_timeout_s:.0f} s")
        kind, msg = self._conn.recv()
        if kind != "ready":
            self.stop()
            raise ExotrajError(f"inference process failed to start: {msg}")

    def stop(self, timeout: float = 5.0) -> None:
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout)
        del self._obs, self._pred
        for shm in (self._shm_o, self._shm_p):
            try:
                shm.close()
                shm.unlink()
            except (FileNotFoundError, OSError):
                pass

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    @property
    def busy(self) -> bool:
        return self._busy

    def submit(self, req_id: int, base_tick: int, obs: np.ndarray) -> bool:
        if self._busy:
            return False
        np.copyto(self._obs, obs)
        self._busy = True
        self._submit_ns = self.clock.now_ns()
        self._conn.send((req_id, base_tick))
        return True

    def poll(self) -> InferenceResult | None:
        if not self._busy or not self._conn.poll():
            return None
        try:
            req_id, base, compute_ns, err = self._conn.recv()
        except (EOFError, OSError) as e:
            self._busy = False
            return InferenceResult(-1, -1, None, self._submit_ns, self.clock.now_ns(), 0,
                                   f"inference process lost ({type(e).__name__})")
        self._busy = False
        pred = None if err else self._pred.copy()
        return InferenceResult(req_id, base, pred, self._submit_ns, self.clock.now_ns(), compute_ns, err)
