"""Deployment: ONNX export of a predictor, an ONNX Runtime backend, latency benchmarks.

- :mod:`exotraj.deploy.onnx_export`: ``export_onnx`` (one graph, raw observation window in
  physical units -> trajectory in physical units) and ``verify_onnx`` (PyTorch vs ONNX Runtime).
- :mod:`exotraj.deploy.ort_backend`: ``OnnxPredictor`` (the same ``predict`` as a torch
  predictor, session tuned for batch-1 latency) and ``load_backend(path, backend)``.
- :mod:`exotraj.deploy.bench`: batch-1 latency of torch eager, torch inference mode and ONNX
  Runtime at NFE 1, 3, 10.
"""
