"""ONNX Runtime inference backend: :class:`OnnxPredictor`, and :func:`load_backend` for the runtime.

An :class:`OnnxPredictor` loads a file written by :func:`exotraj.deploy.onnx_export.export_onnx`,
checks it BEFORE use and refuses, naming the file and the mismatch: a file that is not ONNX or is
corrupt, an ONNX graph that is not an exotraj export (no ``exotraj_format`` metadata), a newer
format version, metadata that contradicts the graph's own input/output shapes, and -- against
what the caller expects (``expect_*``) -- a different feature count, feature names or order,
T_o, T_p or dt. It then offers the torch predictor's interface: ``timing``, ``feature_names``,
``name``, ``nfe``, ``is_flow``, ``predict(obs, nfe=None, noise="zero"|"sample", k=1)``. The NFE is
fixed at export time: asking for another raises (re-export with ``exotraj export --nfe N``).

Session options, tuned for batch-1 latency on this 2-core box (Intel Xeon, 2 vCPUs, ORT 1.32;
cpu-preset fastfm NFE 1, F 10, T_o 250, T_p 40; ``exotraj.deploy.bench.tune_session`` re-measures;
medians of 3 interleaved rounds of 1000 ``predict`` calls; "load" = SCHED_OTHER with other jobs
at load average ~7, "RT" = the same under ``chrt -f 10``, load average ~4):

=======  ========  =========  ================  ===================  ==================
threads  spinning  iobinding  batch-1 override  load: median / p99   RT: median / p99
=======  ========  =========  ================  ===================  ==================
1        off       off        on                1.015 / 12.1 ms      0.699 / 0.909 ms
1        off       on         on                0.964 / 12.6 ms      0.760 / 1.009 ms
1        on        off        on                0.971 / 11.3 ms      0.769 / 1.065 ms
1        on        on         on                0.930 / 9.4 ms       0.792 / 0.986 ms
2        off       off        on                1.713 / 10.2 ms      1.022 / 1.361 ms
2        off       on         on                1.715 / 15.1 ms      0.988 / 1.216 ms
2        on        off        on                1.335 / 28.3 ms      0.900 / 1.157 ms
2        on        on         on                1.255 / 26.6 ms      0.903 / 1.017 ms
1        off       off        off               1.244 / 10.6 ms      0.756 / 1.154 ms
1        off       on         off               1.162 / 13.4 ms      0.650 / 1.047 ms
=======  ========  =========  ================  ===================  ==================

Chosen (``DEFAULT_SESSION``): ``ORT_ENABLE_ALL``, ``ORT_SEQUENTIAL``, inter-op 1 thread;
intra-op threads ``"auto"`` = 1 for models up to 1 M parameters (2 threads: 1.3-1.8x slower on
the cpu preset) and min(2, CPUs) above (paper-size fastfm, 6.6 M: 26 ms on 1 thread, 17 ms on
2); spinning off (no effect with one thread; with two it lowers the median but doubles p99 under
load and burns the core that the I/O and MPC workers need); the batch-1 session fixes the free
``batch`` dimension to 1 so ORT folds the shape computations (289 -> 185 nodes; -20 % median
under load, within noise under RT; other batch sizes use a second session made on first use);
``run_with_iobinding`` over OrtValues bound once on pre-allocated input/output buffers (-5 %
under load, within noise under RT; kept as it is never slower beyond noise). The p99 under load
is the OS scheduler (every configuration 9-28 ms), not ORT: run the runtime's inference worker
at real-time priority, as the RT column does.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from exotraj.errors import ConfigError, ExotrajError
from exotraj.timing import Timing

NOISE_MODES = ("zero", "sample")

#: batch-1 latency defaults, chosen by measurement (module docstring, docs/deploy.md)
DEFAULT_SESSION = dict(intra_op_threads="auto", allow_spinning=False, use_iobinding=True, batch1_override=True)
#: "auto" threads: 1 up to this many parameters (cpu presets, ~0.2 M), else min(2, CPUs)
AUTO_THREADS_MAX_PARAMS = 1_000_000


def auto_threads(n_params: int) -> int:
    """Measured here at batch 1: cpu-preset fastfm (0.19 M) 0.70 ms on 1 thread vs 1.0 ms on 2;
    paper-size fastfm (6.6 M) 26 ms on 1 thread vs 17 ms on 2."""
    return 1 if n_params <= AUTO_THREADS_MAX_PARAMS else max(1, min(2, os.cpu_count() or 1))


def session_options(intra_op_threads: int | None = 1, allow_spinning: bool = False, profile: str | None = None):
    """ORT session options for batch-1 latency (``intra_op_threads=None``: ORT's default)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    if intra_op_threads is not None:
        so.intra_op_num_threads = int(intra_op_threads)
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if allow_spinning else "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 3
    if profile:
        so.enable_profiling = True
        so.profile_file_prefix = str(profile)
    return so


def _int(meta: dict, key: str, path) -> int:
    try:
        return int(meta[key])
    except KeyError:
        raise ExotrajError(f"{path}: exotraj ONNX metadata lacks {key!r}") from None
    except ValueError:
        raise ExotrajError(f"{path}: exotraj ONNX metadata {key!r} = {meta[key]!r} is not an integer") from None


def _json(meta: dict, key: str, path):
    try:
        return json.loads(meta[key])
    except KeyError:
        raise ExotrajError(f"{path}: exotraj ONNX metadata lacks {key!r}") from None
    except ValueError:
        raise ExotrajError(f"{path}: exotraj ONNX metadata {key!r} is not valid JSON") from None


def _proto_dims(value_info) -> list:
    """Static dims of a graph input/output (None for symbolic or unknown)."""
    t = value_info.type.tensor_type
    if not t.HasField("shape"):
        return []
    return [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]


class OnnxPredictor:
    """An exotraj ONNX export run by ONNX Runtime, with the torch predictor's ``predict``."""

    def __init__(self, path: str | Path, expect_feature_names=None, expect_n_features: int | None = None,
                 expect_obs_steps: int | None = None, expect_pred_steps: int | None = None,
                 expect_timing: Timing | None = None,
                 intra_op_threads: int | str | None = DEFAULT_SESSION["intra_op_threads"],
                 allow_spinning: bool = DEFAULT_SESSION["allow_spinning"],
                 use_iobinding: bool = DEFAULT_SESSION["use_iobinding"],
                 batch1_override: bool = DEFAULT_SESSION["batch1_override"], profile: str | None = None):
        from exotraj.deploy.onnx_export import INPUT_NOISE, INPUT_OBS, ONNX_FORMAT, ONNX_FORMAT_VERSION, OUTPUT

        self.path = Path(path)
        p = self.path
        if not p.is_file():
            raise ExotrajError(f"{p}: no such ONNX model file")
        import onnx
        import onnxruntime as ort

        try:
            proto = onnx.load(str(p), load_external_data=False)
        except Exception as e:
            raise ExotrajError(f"{p}: not a readable ONNX file, corrupt or truncated "
                               f"({type(e).__name__}: {str(e)[:160]})") from None
        meta = {m.key: m.value for m in proto.metadata_props}
        if meta.get("exotraj_format") != ONNX_FORMAT:
            raise ExotrajError(f"{p}: not an exotraj predictor export (ONNX metadata 'exotraj_format' is "
                               f"{meta.get('exotraj_format')!r}, expected {ONNX_FORMAT!r}); export one with "
                               "`exotraj export RUN_DIR --onnx OUT.onnx`")
        version = _int(meta, "exotraj_format_version", p)
        if version > ONNX_FORMAT_VERSION:
            raise ExotrajError(f"{p}: exotraj ONNX format version {version} is newer than this exotraj "
                               f"({ONNX_FORMAT_VERSION})")
        self.metadata = meta
        self.name = self.model_name = meta.get("model", "?")
        self.preset = meta.get("preset")
        self.nfe = _int(meta, "nfe", p)
        self.is_flow = bool(_json(meta, "is_flow", p))
        self.feature_names = tuple(_json(meta, "feature_names", p))
        self.config = _json(meta, "config", p)
        self.opset = _int(meta, "opset", p)
        self.preprocess = json.loads(meta["preprocess"]) if meta.get("preprocess") else None  # runtime: preprocess_of
        try:
            self.timing = Timing.from_dict(_json(meta, "timing", p))
        except ExotrajError:
            raise
        except Exception as e:
            raise ExotrajError(f"{p}: exotraj ONNX metadata 'timing' is invalid ({e})") from None
        F, T_o, T_p = _int(meta, "n_features", p), _int(meta, "obs_steps", p), _int(meta, "pred_steps", p)
        if F != len(self.feature_names):
            raise ExotrajError(f"{p}: metadata says n_features = {F} but lists {len(self.feature_names)} feature names")
        if (T_o, T_p) != (self.timing.obs_steps, self.timing.pred_steps):
            raise ExotrajError(f"{p}: metadata obs_steps/pred_steps ({T_o}, {T_p}) contradict its timing "
                               f"({self.timing.obs_steps}, {self.timing.pred_steps})")
        self._check_expectations(expect_feature_names, expect_n_features, expect_obs_steps, expect_pred_steps,
                                 expect_timing)
        graph_in = {i.name: i for i in proto.graph.input}
        graph_out = list(proto.graph.output)
        want_in = [INPUT_OBS, INPUT_NOISE] if self.is_flow else [INPUT_OBS]
        if sorted(graph_in) != sorted(want_in):
            raise ExotrajError(f"{p}: graph inputs {sorted(graph_in)} do not match an exotraj "
                               f"{'flow' if self.is_flow else 'regressor'} export ({want_in})")
        if len(graph_out) != 1 or graph_out[0].name != OUTPUT:
            raise ExotrajError(f"{p}: graph outputs {[o.name for o in graph_out]}, expected [{OUTPUT!r}]")
        for node, want in ((graph_in[INPUT_OBS], [None, T_o, F]), (graph_out[0], [None, T_p, 4]),
                           *(((graph_in[INPUT_NOISE], [None, T_p, 4]),) if self.is_flow else ())):
            got = _proto_dims(node)
            if len(got) != 3 or any(w is not None and g is not None and g != w for g, w in zip(got, want)):
                raise ExotrajError(f"{p}: graph {node.name!r} has shape {got}, but its metadata says "
                                   f"[batch, {want[1]}, {want[2]}]")
        self.n_params = int(sum(int(np.prod(t.dims)) for t in proto.graph.initializer))
        if intra_op_threads == "auto":
            intra_op_threads = auto_threads(self.n_params)
        self._bytes = proto.SerializeToString()
        del proto
        self._opts = dict(intra_op_threads=intra_op_threads, allow_spinning=bool(allow_spinning), profile=profile)
        self._session = None
        # batch-1 session: the free 'batch' dimension fixed to 1, so ORT folds every shape
        # computation at load time (289 -> 185 nodes for the cpu fastfm; module docstring)
        self.batch1_override = bool(batch1_override)
        self.session1 = self._make_session(1 if self.batch1_override else None)
        self._in_obs, self._in_noise, self._out = INPUT_OBS, INPUT_NOISE, OUTPUT
        self.use_iobinding = bool(use_iobinding)
        self.session_config = dict(intra_op_threads=intra_op_threads, allow_spinning=bool(allow_spinning),
                                   use_iobinding=self.use_iobinding, batch1_override=self.batch1_override)
        # pre-allocated batch-1 buffers (and, with iobinding, pre-bound OrtValues over them)
        self._obs1 = np.zeros((1, T_o, F), dtype=np.float32)
        self._noise1 = np.zeros((1, T_p, 4), dtype=np.float32)
        self._out1 = np.zeros((1, T_p, 4), dtype=np.float32)
        self._feed1 = {INPUT_OBS: self._obs1}
        if self.is_flow:
            self._feed1[INPUT_NOISE] = self._noise1
        self._outnames = [OUTPUT]
        self._io = None
        if self.use_iobinding:
            self._io = self.session1.io_binding()
            self._ov = {k: ort.OrtValue.ortvalue_from_numpy(v) for k, v in self._feed1.items()}
            self._ov_out = ort.OrtValue.ortvalue_from_numpy(self._out1)
            for k, v in self._ov.items():
                self._io.bind_ortvalue_input(k, v)
            self._io.bind_ortvalue_output(OUTPUT, self._ov_out)

    # -- validation --------------------------------------------------------------------------
    def _check_expectations(self, names, n_features, obs_steps, pred_steps, timing: Timing | None) -> None:
        p = self.path
        F = len(self.feature_names)
        if timing is not None:
            obs_steps = timing.obs_steps if obs_steps is None else obs_steps
            pred_steps = timing.pred_steps if pred_steps is None else pred_steps
            if abs(float(timing.dt) - float(self.timing.dt)) > 1e-12:
                raise ExotrajError(f"{p}: model was exported for dt = {self.timing.dt} s, the runtime runs at "
                                   f"dt = {timing.dt} s")
        if names is not None:
            names = tuple(names)
            n_features = len(names) if n_features is None else n_features
        if n_features is not None and int(n_features) != F:
            raise ExotrajError(f"{p}: model expects {F} features, the caller provides {n_features} "
                               f"(model features: {list(self.feature_names)})")
        if names is not None and names != self.feature_names:
            if set(names) == set(self.feature_names):
                raise ExotrajError(f"{p}: feature order differs: model {list(self.feature_names)}, "
                                   f"caller {list(names)}")
            missing = [n for n in self.feature_names if n not in names]
            extra = [n for n in names if n not in self.feature_names]
            raise ExotrajError(f"{p}: feature names differ: the model needs {missing} that the caller lacks"
                               f"{f'; the caller has {extra} that the model does not use' if extra else ''}")
        if obs_steps is not None and int(obs_steps) != self.timing.obs_steps:
            raise ExotrajError(f"{p}: model observes T_o = {self.timing.obs_steps} steps, the caller provides "
                               f"windows of T_o = {obs_steps}")
        if pred_steps is not None and int(pred_steps) != self.timing.pred_steps:
            raise ExotrajError(f"{p}: model predicts T_p = {self.timing.pred_steps} steps, the caller expects "
                               f"T_p = {pred_steps}")

    # -- sizes (as the torch Predictor) ------------------------------------------------------
    @property
    def n_features(self) -> int:
        return len(self.feature_names)

    @property
    def obs_steps(self) -> int:
        return self.timing.obs_steps

    @property
    def pred_steps(self) -> int:
        return self.timing.pred_steps

    def _check_obs(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim == 2:
            obs = obs[None]
        want = (self.obs_steps, self.n_features)
        if obs.ndim != 3 or obs.shape[1:] != want:
            raise ExotrajError(f"{self.path.name}: observation must have shape [B, {want[0]}, {want[1]}] "
                               f"(T_o, features), got {list(obs.shape)}")
        return obs

    # -- inference ---------------------------------------------------------------------------
    def run1(self, obs1: np.ndarray, noise1: np.ndarray | None = None) -> np.ndarray:
        """Batch-1 fast path: ``obs1`` ``[1, T_o, F]`` (or ``[T_o, F]``) -> ``[1, T_p, 4]`` (a view of an
        internal buffer, overwritten by the next call: copy it to keep it)."""
        np.copyto(self._obs1, obs1.reshape(self._obs1.shape), casting="same_kind")
        if self.is_flow:
            if noise1 is None:
                self._noise1.fill(0.0)
            else:
                np.copyto(self._noise1, noise1.reshape(self._noise1.shape), casting="same_kind")
        if self._io is not None:
            self.session1.run_with_iobinding(self._io)
            return self._out1
        return self.session1.run(self._outnames, self._feed1)[0]

    def run_raw(self, obs: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """Any batch: physical ``obs`` ``[B, T_o, F]``, normalised ``noise`` ``[B, T_p, 4]`` or None (zeros)."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if len(obs) == 1:
            return self.run1(obs, None if noise is None else np.asarray(noise, dtype=np.float32)).copy()
        feed = {self._in_obs: obs}
        if self.is_flow:
            feed[self._in_noise] = (np.zeros((len(obs), self.pred_steps, 4), dtype=np.float32) if noise is None
                                    else np.ascontiguousarray(noise, dtype=np.float32))
        return self.session.run(self._outnames, feed)[0]

    def predict(self, obs: np.ndarray, nfe: int | None = None, noise: str = "zero", k: int = 1,
                generator=None) -> np.ndarray:
        """Physical-unit trajectories ``[B, T_p, 4]`` (``[B, k, T_p, 4]`` when ``k > 1``).

        ``generator``: a ``numpy.random.Generator`` or a ``torch.Generator`` (same draws as the
        torch predictor) for ``noise="sample"``.
        """
        if noise not in NOISE_MODES:
            raise ConfigError(f"noise must be one of {NOISE_MODES}, got {noise!r}")
        if k < 1:
            raise ConfigError(f"k must be >= 1, got {k}")
        if nfe is not None and nfe != self.nfe:
            raise ExotrajError(f"{self.path}: this ONNX model was exported with nfe = {self.nfe} Euler steps in the "
                               f"graph; nfe = {nfe} needs another export (`exotraj export RUN_DIR --onnx OUT.onnx "
                               f"--nfe {nfe}`)")
        obs = self._check_obs(obs)
        B = obs.shape[0]
        if k > 1:
            obs = np.repeat(obs, k, axis=0)
        z = None
        if self.is_flow and noise == "sample":
            shape = (obs.shape[0], self.pred_steps, 4)
            if generator is None or isinstance(generator, np.random.Generator):
                z = (generator or np.random.default_rng()).standard_normal(shape, dtype=np.float32)
            else:  # a torch.Generator: the torch predictor's draws
                import torch

                z = torch.randn(shape, generator=generator).numpy()
        y = self.run_raw(obs, z)
        if k > 1:
            y = y.reshape(B, k, self.pred_steps, 4)
        return y

    __call__ = predict

    def _make_session(self, batch: int | None):
        import onnxruntime as ort

        so = session_options(**self._opts)
        if batch is not None:
            so.add_free_dimension_override_by_name("batch", int(batch))
        try:
            return ort.InferenceSession(self._bytes, so, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise ExotrajError(f"{self.path}: ONNX Runtime cannot load this graph "
                               f"({type(e).__name__}: {str(e)[:200]})") from None

    @property
    def session(self):
        """The any-batch session (created on first use; batch 1 runs on ``session1``)."""
        if self._session is None:
            self._session = self.session1 if not self.batch1_override else self._make_session(None)
        return self._session

    def end_profiling(self) -> str:
        """Stop ORT profiling of the batch-1 session (``profile=`` given); the JSON trace's path."""
        return self.session1.end_profiling()

    def __repr__(self) -> str:
        return (f"OnnxPredictor({str(self.path)!r}, model={self.name}, preset={self.preset}, nfe={self.nfe}, "
                f"F={self.n_features}, T_o={self.obs_steps}, T_p={self.pred_steps})")


def _is_run_dir(p: Path) -> bool:
    return p.is_dir() or p.name == "model.pt"


def load_backend(path: str | Path, backend: str = "torch", **expect):
    """The runtime's predictor for ``path`` with ``backend`` ``"torch"`` or ``"onnx"``.

    - ``"torch"``: ``path`` is a run dir (or its ``model.pt``): :func:`exotraj.models.registry.load_predictor`.
    - ``"onnx"``: ``path`` is an ``.onnx`` file, or a run dir whose ``model.onnx`` is used; if that
      is absent or older than ``model.pt`` it is exported first (and checked against PyTorch).
    ``expect``: ``expect_feature_names``, ``expect_n_features``, ``expect_obs_steps``,
    ``expect_pred_steps``, ``expect_timing`` (both backends; a mismatch raises before any loop).
    """
    p = Path(path)
    if backend == "torch":
        if p.suffix == ".onnx":
            raise ExotrajError(f"{p}: the torch backend needs a run dir (RUN_DIR/model.pt), not an ONNX file; "
                               "use --backend onnx")
        from exotraj.models.registry import load_predictor

        from exotraj.models.registry import read_payload

        rd = p.parent if p.name == "model.pt" else p
        model = load_predictor(rd)
        if getattr(model, "preprocess", None) is None:
            model.preprocess = read_payload(rd).get("preprocess")  # for runtime.inference.preprocess_of
        _check_torch_expectations(model, p, **expect)
        return model
    if backend != "onnx":
        raise ConfigError(f"unknown inference backend {backend!r}; known: torch, onnx")
    if _is_run_dir(p):
        run_dir = p.parent if p.name == "model.pt" else p
        onnx_path = run_dir / "model.onnx"
        pt = run_dir / "model.pt"
        if not onnx_path.exists() or (pt.exists() and pt.stat().st_mtime > onnx_path.stat().st_mtime):
            ensure_onnx(run_dir, onnx_path)
        p = onnx_path
    return OnnxPredictor(p, **expect)


def ensure_onnx(run_dir: str | Path, onnx_path: str | Path | None = None, nfe: int | None = None) -> Path:
    """Export ``run_dir/model.pt`` to ``onnx_path`` (default ``run_dir/model.onnx``) and check parity
    on windows drawn from the model's own input statistics."""
    from exotraj.deploy.onnx_export import export_onnx, verify_onnx
    from exotraj.models.registry import load_predictor

    run_dir = Path(run_dir)
    onnx_path = Path(onnx_path) if onnx_path else run_dir / "model.onnx"
    from exotraj.models.registry import read_payload

    model = load_predictor(run_dir)
    export_onnx(model, onnx_path, nfe=nfe, preprocess=read_payload(run_dir).get("preprocess"))
    rng = np.random.default_rng(0)
    w = (rng.standard_normal((8, model.obs_steps, model.n_features)) * model.normalizer.feat_std
         + model.normalizer.feat_mean).astype(np.float32)
    try:
        verify_onnx(model, onnx_path, w)
    except ExotrajError:
        os.replace(onnx_path, onnx_path.with_name(onnx_path.name + ".failed"))
        raise
    return onnx_path


def _check_torch_expectations(model, p, expect_feature_names=None, expect_n_features=None, expect_obs_steps=None,
                              expect_pred_steps=None, expect_timing=None) -> None:
    F = model.n_features
    if expect_n_features is not None and int(expect_n_features) != F:
        raise ExotrajError(f"{p}: model expects {F} features, the caller provides {expect_n_features}")
    if expect_feature_names is not None and tuple(expect_feature_names) != tuple(model.feature_names):
        raise ExotrajError(f"{p}: feature names/order differ: model {list(model.feature_names)}, caller "
                           f"{list(expect_feature_names)}")
    t = expect_timing
    T_o = expect_obs_steps if expect_obs_steps is not None else (t.obs_steps if t else None)
    T_p = expect_pred_steps if expect_pred_steps is not None else (t.pred_steps if t else None)
    if T_o is not None and int(T_o) != model.obs_steps:
        raise ExotrajError(f"{p}: model observes T_o = {model.obs_steps} steps, the caller provides T_o = {T_o}")
    if T_p is not None and int(T_p) != model.pred_steps:
        raise ExotrajError(f"{p}: model predicts T_p = {model.pred_steps} steps, the caller expects T_p = {T_p}")
    if t is not None and abs(float(t.dt) - float(model.timing.dt)) > 1e-12:
        raise ExotrajError(f"{p}: model was trained for dt = {model.timing.dt} s, the runtime runs at dt = {t.dt} s")
