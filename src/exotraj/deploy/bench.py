"""Batch-1 latency of a predictor: torch eager, torch inference mode, ONNX Runtime (SPEC section 3).

For each run dir, each runtime and (flow models) NFE 1, 3 and 10, the same computation is timed:
one raw observation window ``[1, T_o, F]`` in physical units -> trajectory ``[1, T_p, 4]`` in
physical units, numpy in and out (noise zeros, pre-allocated):

- ``torch``: the exported wrapper (normalise -> ``forward`` -> denormalise) called under
  ``torch.no_grad()``, including ``torch.from_numpy`` and ``.numpy()``;
- ``torch_inference``: the same under ``torch.inference_mode()``;
- ``onnx``: :meth:`OnnxPredictor.predict` on the graph exported at that NFE (default session
  options of :mod:`exotraj.deploy.ort_backend`).

Warm-up calls are excluded; the garbage collector is paused while timing; median and p99 are
over ``iters`` calls (``time.perf_counter_ns``). The machine is named in every row.
"""

from __future__ import annotations

import gc
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

FLOW_NFES = (1, 3, 10)
RUNTIMES = ("torch", "torch_inference", "onnx")


def machine_info() -> dict:
    import onnxruntime as ort
    import torch

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        n_avail = len(os.sched_getaffinity(0))
    except AttributeError:
        n_avail = os.cpu_count()
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    try:  # SCHED_FIFO / SCHED_RR when run under e.g. `chrt -f 10` (as a real-time loop would)
        pol = os.sched_getscheduler(0)
        sched = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
                 if hasattr(os, n)}.get(pol, str(pol))
        if sched in ("SCHED_FIFO", "SCHED_RR"):
            sched += f" priority {os.sched_getparam(0).sched_priority}"
    except (AttributeError, OSError):
        sched = None
    u = platform.uname()
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "cpus_available": n_avail,
            "uname": f"{u.system} {u.release} {u.machine}", "python": platform.python_version(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(), "onnxruntime": ort.__version__,
            "load_avg_1min": None if load is None else round(load, 2), "scheduler": sched}


def time_fn(fn, iters: int = 300, warmup: int = 30) -> dict:
    """Median / p99 / mean / min of ``fn()`` in ms over ``iters`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    ts = np.empty(iters, dtype=np.int64)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        pc = time.perf_counter_ns
        for i in range(iters):
            t0 = pc()
            fn()
            ts[i] = pc() - t0
    finally:
        if gc_was:
            gc.enable()
    ms = ts / 1e6
    return {"median_ms": round(float(np.median(ms)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "mean_ms": round(float(ms.mean()), 4), "min_ms": round(float(ms.min()), 4), "iters": int(iters),
            "warmup": int(warmup)}


def example_window(model, seed: int = 0) -> np.ndarray:
    """One plausible raw window ``[1, T_o, F]`` from the model's input statistics."""
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((1, model.obs_steps, model.n_features)) * model.normalizer.feat_std
            + model.normalizer.feat_mean).astype(np.float32)


def torch_fn(model, nfe: int, inference_mode: bool):
    import torch

    from exotraj.deploy.onnx_export import make_wrapper

    wrapper = make_wrapper(model, nfe).eval()
    model.eval()
    noise = torch.zeros(1, model.pred_steps, 4) if model.is_flow else None
    ctx = torch.inference_mode if inference_mode else torch.no_grad

    def fn(obs: np.ndarray) -> np.ndarray:
        with ctx():
            return wrapper(torch.from_numpy(obs), noise).numpy()

    return fn


def bench_model(model, nfes=None, runtimes=RUNTIMES, iters: int = 300, warmup: int = 30,
                workdir: str | Path | None = None, label: str | None = None, log=None) -> list[dict]:
    """Rows ``{"model", "runtime", "nfe", "median_ms", "p99_ms", ...}`` for one predictor."""
    from exotraj.deploy.onnx_export import export_onnx, torch_reference
    from exotraj.deploy.ort_backend import OnnxPredictor

    nfes = tuple(nfes or (FLOW_NFES if model.is_flow else (1,)))
    if not model.is_flow:
        nfes = (1,)
    obs = example_window(model)
    rows = []
    tmp = None
    if "onnx" in runtimes and workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="exotraj-bench-")
        workdir = tmp.name
    base = {"model": model.name, "preset": model.preset, "n_params": int(model.n_parameters())}
    if label:
        base["run"] = label
    try:
        for nfe in nfes:
            for rt in runtimes:
                if rt in ("torch", "torch_inference"):
                    fn = torch_fn(model, nfe, rt == "torch_inference")
                    call = lambda: fn(obs)  # noqa: E731
                elif rt == "onnx":
                    path = Path(workdir) / f"{model.name}_{model.preset}_nfe{nfe}.onnx"
                    if not path.exists():
                        if log:
                            log(f"exporting {model.name} ({model.preset}) at NFE {nfe} ...")
                        export_onnx(model, path, nfe=nfe)
                    onx = OnnxPredictor(path)
                    ref = torch_reference(model, obs, nfe)
                    diff = float(np.abs(onx.predict(obs) - ref).max())
                    call = lambda: onx.predict(obs)  # noqa: E731
                else:
                    raise ValueError(f"unknown runtime {rt!r}; known: {RUNTIMES}")
                r = dict(base, runtime=rt, nfe=int(nfe), **time_fn(call, iters, warmup))
                if rt == "onnx":
                    r["onnx_max_abs_diff"] = diff
                    r["ort_session"] = onx.session_config
                rows.append(r)
                if log:
                    log(f"{model.name:12s} {rt:16s} nfe={nfe:<3d} median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms")
    finally:
        if tmp is not None:
            tmp.cleanup()
    return rows


def bench_run_dirs(run_dirs, nfes=None, runtimes=RUNTIMES, iters: int = 300, warmup: int = 30, log=None,
                   torch_threads: int | None = 1) -> list[dict]:
    """Rows for every run dir, on this machine, in one process.

    ``torch_threads``: ``torch.set_num_threads`` for the torch runtimes (default 1, like the ORT
    session's one intra-op thread; measured here, 2 threads on this 2-core box under load made
    batch-1 fastfm 30x slower: median 3 ms -> 100 ms); ``None`` keeps torch's default.
    """
    import torch

    from exotraj.models.registry import load_predictor

    old = torch.get_num_threads()
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    try:
        machine = machine_info()
        rows = []
        for rd in run_dirs:
            model = load_predictor(rd)
            for r in bench_model(model, nfes, runtimes, iters, warmup, label=str(rd), log=log):
                r["machine"] = machine
                rows.append(r)
    finally:
        torch.set_num_threads(old)
    return rows


def markdown_table(rows: list[dict]) -> str:
    lines = ["| model | preset | params | runtime | NFE | median ms | p99 ms |",
             "|---|---|---:|---|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r.get('preset')} | {r.get('n_params', '')} | {r['runtime']} | {r['nfe']} "
                     f"| {r['median_ms']:.3f} | {r['p99_ms']:.3f} |")
    if rows and "machine" in rows[0]:
        m = rows[0]["machine"]
        lines.append("")
        lines.append(f"Machine: {m['cpu']} ({m['cpus_available']} of {m['cpu_count']} CPUs), {m['uname']}, "
                     f"torch {m['torch']} ({m['torch_threads']} threads), onnxruntime {m['onnxruntime']}, "
                     f"load average {m['load_avg_1min']}, scheduler {m.get('scheduler')}; batch 1, median and p99 over {rows[0]['iters']} calls "
                     f"after {rows[0]['warmup']} warm-up calls.")
    return "\n".join(lines)


def tune_session(onnx_path: str | Path, iters: int = 1000, warmup: int = 100, rounds: int = 3, log=None) -> list[dict]:
    """Batch-1 latency of the ORT session option grid (threads x spinning x iobinding), interleaved
    over ``rounds`` so that background load hits every configuration alike."""
    from exotraj.deploy.ort_backend import OnnxPredictor

    configs = [dict(intra_op_threads=t, allow_spinning=s, use_iobinding=b, batch1_override=True)
               for t in (1, 2) for s in (False, True) for b in (False, True)]
    configs += [dict(intra_op_threads=1, allow_spinning=False, use_iobinding=b, batch1_override=False)
                for b in (False, True)]
    preds = [OnnxPredictor(onnx_path, **c) for c in configs]
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((1, preds[0].obs_steps, preds[0].n_features)).astype(np.float32)
    times: list[list[dict]] = [[] for _ in configs]
    for _ in range(rounds):
        for i, p in enumerate(preds):
            times[i].append(time_fn(lambda: p.predict(obs), iters, warmup))
    rows = []
    for c, ts in zip(configs, times):
        r = dict(c, median_ms=round(float(np.median([t["median_ms"] for t in ts])), 4),
                 p99_ms=round(float(np.median([t["p99_ms"] for t in ts])), 4), rounds=rounds, iters=iters)
        rows.append(r)
        if log:
            log(f"threads={c['intra_op_threads']} spinning={int(c['allow_spinning'])} iobinding={int(c['use_iobinding'])}"
                f" batch1_override={int(c['batch1_override'])}"
                f"  median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms")
    return rows
