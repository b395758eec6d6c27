"""Training pipeline of the pipe detector (optional ``train`` extra: torch; never run in CI).

``model`` holds the network (PipeNet, a small single-stage anchor-free detector of our own
design), ``data`` the labelled image sources (simulator YOLO exports and drawn scenes with
underwater degradations), ``train`` the target assignment, loss, training loop and the ONNX
export that follows the contract of :mod:`usm_autonomy.perception.onnx_detector`.
"""

from __future__ import annotations

__all__: list[str] = []
