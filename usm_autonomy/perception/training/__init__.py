"""Training pipeline of the pipe detector (optional ``train`` extra: torch; never run in CI).

``model`` holds the network (PipeNet, a small single-stage anchor-free detector of our own
design), ``data`` the labelled image sources (simulator YOLO exports and drawn scenes with
underwater degradations), ``simgen`` the randomised simulator scenes and camera poses that
generate the training and held-out sets, ``visibility`` the labelling rule that keeps only the
visible part of an object, ``train`` the target assignment, loss, training loop and the ONNX
export that follows the contract of :mod:`usm_autonomy.perception.onnx_detector`, and
``heldout`` the evaluation table (hard subsets, baselines, temporal filter). Only ``model`` and
``train`` need torch.
"""

from __future__ import annotations

__all__: list[str] = []
