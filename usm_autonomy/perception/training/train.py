"""Target assignment, loss, training loop and ONNX export of PipeNet.

Assignment (FCOS-style centre sampling): each ground-truth box goes to the pyramid level whose
size range holds its longer side (< 64 px: stride 8, < 160 px: 16, else 32, in network pixels)
and to the cells of that level whose centre lies inside the box and within ``radius`` cells of
the box centre; a cell claimed by two boxes keeps the smaller. Loss: BCE objectness on all
cells, BCE class on positives, L1 on ``(tx, ty, tw, th)`` plus GIoU on the decoded boxes.
Export: ONNX opset 17 with the static input ``(1, 3, H, W)`` and the contract's metadata.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from usm_autonomy.perception.boxes import letterbox
from usm_autonomy.perception.detector import CLASS_NAMES
from usm_autonomy.perception.onnx_detector import LAYOUT, make_grid
from usm_autonomy.perception.training.data import Sample, degrade, drawn_sample, load_yolo_export
from usm_autonomy.perception.training.model import STRIDES, PipeNet

__all__ = ["assign_targets", "detection_loss", "prepare", "random_crop", "to_batch", "train",
           "export_onnx", "init_from_onnx", "freeze_batchnorm", "main"]

INPUT_HW = (256, 320)
CROP_HW = (128, 160)
LEVEL_MAX_PX = (64.0, 160.0, math.inf)


def assign_targets(boxes_net: np.ndarray, class_ids: np.ndarray, cells: np.ndarray,
                   strides: np.ndarray, radius: float = 2.5) -> tuple[np.ndarray, ...]:
    """Per-cell objectness (A,), class (A,), raw box targets (A, 4) and GT boxes (A, 4)."""
    n = len(cells)
    obj = np.zeros(n, np.float32)
    cls = np.zeros(n, np.int64)
    tbox = np.zeros((n, 4), np.float32)
    gt = np.zeros((n, 4), np.float32)
    area_best = np.full(n, np.inf)
    level_of = np.zeros(n, np.int64)
    for k, s in enumerate(STRIDES):
        level_of[strides == s] = k
    for b, c in zip(boxes_net, class_ids, strict=True):
        w, h = b[2] - b[0], b[3] - b[1]
        if w < 2 or h < 2:
            continue
        side = max(w, h)
        lvl = next(k for k, hi in enumerate(LEVEL_MAX_PX) if side < hi)
        sel = level_of == lvl
        s = float(STRIDES[lvl])
        centre = np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])
        pc = cells * strides[:, None]
        inside = (pc[:, 0] > b[0]) & (pc[:, 0] < b[2]) & (pc[:, 1] > b[1]) & (pc[:, 1] < b[3])
        near = np.all(np.abs(pc - centre) <= radius * s, axis=1)
        pos = sel & inside & near & (w * h < area_best)
        if not np.any(pos) and np.any(sel):  # tiny box: its nearest cell of the level
            d = np.where(sel, np.linalg.norm(pc - centre, axis=1), np.inf)
            pos = np.zeros(n, bool)
            pos[int(np.argmin(d))] = True
        obj[pos] = 1.0
        cls[pos] = c
        area_best[pos] = w * h
        tbox[pos, 0] = centre[0] / s - cells[pos, 0]
        tbox[pos, 1] = centre[1] / s - cells[pos, 1]
        tbox[pos, 2] = math.log(w / s)
        tbox[pos, 3] = math.log(h / s)
        gt[pos] = b
    return obj, cls, tbox, gt


def _giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    x1 = torch.maximum(a[:, 0], b[:, 0])
    y1 = torch.maximum(a[:, 1], b[:, 1])
    x2 = torch.minimum(a[:, 2], b[:, 2])
    y2 = torch.minimum(a[:, 3], b[:, 3])
    inter = (x2 - x1).clamp(min=0) * (y2 - y1).clamp(min=0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a + area_b - inter + 1e-7
    cw = torch.maximum(a[:, 2], b[:, 2]) - torch.minimum(a[:, 0], b[:, 0])
    ch = torch.maximum(a[:, 3], b[:, 3]) - torch.minimum(a[:, 1], b[:, 1])
    hull = cw * ch + 1e-7
    return inter / union - (hull - union) / hull


def detection_loss(pred: torch.Tensor, obj: torch.Tensor, cls: torch.Tensor, tbox: torch.Tensor,
                   gt: torch.Tensor, cells: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
    """Objectness BCE + positives' class BCE + L1 + (1 - GIoU)."""
    bce = nn.functional.binary_cross_entropy_with_logits
    l_obj = bce(pred[..., 4], obj, reduction="sum")
    pos = obj > 0.5
    n_pos = max(1.0, float(pos.sum()))
    if not torch.any(pos):
        return l_obj / n_pos
    pp = pred[pos]
    onehot = nn.functional.one_hot(cls[pos], pp.shape[1] - 5).float()
    l_cls = bce(pp[:, 5:], onehot, reduction="sum")
    l_l1 = torch.abs(pp[:, :4] - tbox[pos]).sum()
    c = cells.expand(pred.shape[0], -1, -1)[pos]
    s = strides.expand(pred.shape[0], -1)[pos][:, None]
    cxy = (c + pp[:, 0:2]) * s
    wh = torch.exp(pp[:, 2:4].clamp(-6, 6)) * s
    box = torch.cat([cxy - wh / 2, cxy + wh / 2], dim=1)
    l_giou = (1.0 - _giou(box, gt[pos])).sum()
    return (l_obj + l_cls + 0.5 * l_l1 + 2.0 * l_giou) / n_pos


def prepare(samples: list[Sample]) -> list[Sample]:
    """Letterbox every sample once to the network input (boxes in network pixels)."""
    out = []
    for smp in samples:
        boxed, lb = letterbox(np.ascontiguousarray(smp.image_bgr), INPUT_HW)
        out.append(Sample(boxed, lb.to_network(smp.boxes_px), smp.class_ids, smp.tag))
    return out


def random_crop(img: np.ndarray, boxes: np.ndarray, class_ids: np.ndarray, hw: tuple[int, int],
                rng: np.random.Generator, min_keep: float = 0.4
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random ``hw`` window; boxes are clipped and kept with >= ``min_keep`` of their area."""
    h, w = img.shape[:2]
    y0, x0 = int(rng.integers(0, h - hw[0] + 1)), int(rng.integers(0, w - hw[1] + 1))
    b = boxes - np.array([x0, y0, x0, y0], float)
    c = np.clip(b, 0.0, np.array([hw[1], hw[0], hw[1], hw[0]], float))
    area = np.maximum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), 1e-9)
    area_c = np.clip(c[:, 2] - c[:, 0], 0, None) * np.clip(c[:, 3] - c[:, 1], 0, None)
    keep = (area_c / area >= min_keep) & (c[:, 2] - c[:, 0] >= 3) & (c[:, 3] - c[:, 1] >= 3)
    return img[y0:y0 + hw[0], x0:x0 + hw[1]], c[keep], class_ids[keep]


def to_batch(samples: list[Sample], rng: np.random.Generator, cells: np.ndarray,
             strides: np.ndarray, augment: bool = True, prepared: bool = False,
             crop_hw: tuple[int, int] | None = None) -> tuple[torch.Tensor, ...]:
    """Letterboxed image tensor and per-cell targets for a list of samples.

    ``prepared`` samples are already letterboxed (:func:`prepare`); augmentation (the
    degradations of :func:`..data.degrade`, milder for simulator frames, which carry their
    own water, and a horizontal flip) runs at network resolution. ``crop_hw`` trains on
    random windows (``cells``/``strides`` must be the grid of that size): 4x cheaper steps
    at 128 x 160, the fully convolutional network is exported at the full input size.
    """
    xs, targets = [], []
    for smp in samples:
        if prepared:
            img, boxes = smp.image_bgr, smp.boxes_px.copy()
        else:
            img, lb = letterbox(np.ascontiguousarray(smp.image_bgr), INPUT_HW)
            boxes = lb.to_network(smp.boxes_px)
        class_ids = smp.class_ids
        if crop_hw is not None:
            img, boxes, class_ids = random_crop(img, boxes, class_ids, crop_hw, rng)
        if augment:
            img = degrade(img, rng, mild=smp.tag.startswith("sim"))
            if rng.random() < 0.5:
                img = img[:, ::-1]
                boxes[:, [0, 2]] = img.shape[1] - boxes[:, [2, 0]]
        xs.append(np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1)).astype(np.float32)
                  / 255.0)
        targets.append(assign_targets(boxes, class_ids, cells, strides))
    x = torch.from_numpy(np.stack(xs))
    return (x,) + tuple(torch.from_numpy(np.stack(t)) for t in zip(*targets, strict=True))


def _scan(roots: list[str], seen: set[Path]) -> list[Sample]:
    """Complete scene folders (``scene.json`` written last) under ``roots`` not yet loaded."""
    new: list[Sample] = []
    for root in roots:
        for mav in sorted(Path(root).rglob("mav0")):
            scene = mav.parent
            if scene in seen or not ((scene / "scene.json").is_file()
                                     or (mav / "truth" / "instances.csv").is_file()):
                continue
            seen.add(scene)
            new += prepare(load_yolo_export(scene))
    return new


def init_from_onnx(model: PipeNet, path: str | Path) -> PipeNet:
    """Load an exported PipeNet's weights (BatchNorm folded into the convolutions) into ``model``.

    The exporter folds each BatchNorm into the preceding convolution, so every conv gets the
    folded weight and bias and its BatchNorm becomes the identity (mean 0, variance 1, scale
    sqrt(1 + eps), shift = folded bias). Convolutions are paired with the graph's Conv nodes
    in execution order (a shared head appears once per level in both). Train such a model
    with :func:`freeze_batchnorm`: batch statistics would undo the folding.
    """
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    consts = {n.output[0]: numpy_helper.to_array(n.attribute[0].t) for n in graph.node
              if n.op_type == "Constant" and n.attribute and n.attribute[0].type == 4}
    inits.update(consts)
    for n in graph.node:  # a shared head's weights reach its later uses through Identity
        if n.op_type == "Identity" and n.input[0] in inits:
            inits[n.output[0]] = inits[n.input[0]]
    conv_nodes = [n for n in graph.node if n.op_type == "Conv"]
    order: list[nn.Conv2d] = []
    hooks = [m.register_forward_pre_hook(lambda mod, _x: order.append(mod))
             for m in model.modules() if isinstance(m, nn.Conv2d)]
    model.eval()
    with torch.no_grad():
        model(torch.zeros(1, 3, *INPUT_HW))
    for h in hooks:
        h.remove()
    if len(order) != len(conv_nodes):
        raise ValueError(f"{path}: {len(conv_nodes)} Conv nodes, the model runs {len(order)}")
    bn_after = {}
    mods = list(model.modules())
    for m in mods:
        if isinstance(m, nn.Sequential) and len(m) == 3 and isinstance(m[1], nn.BatchNorm2d):
            bn_after[id(m[0])] = m[1]
    with torch.no_grad():
        for conv, node in zip(order, conv_nodes, strict=True):
            w = torch.from_numpy(inits[node.input[1]].copy())
            b = torch.from_numpy(inits[node.input[2]].copy()) if len(node.input) > 2 else None
            if w.shape != conv.weight.shape:
                raise ValueError(f"{path}: {node.name} weight {tuple(w.shape)} != "
                                 f"{tuple(conv.weight.shape)}")
            conv.weight.copy_(w)
            bn = bn_after.get(id(conv))
            if bn is not None:
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0)
                bn.weight.fill_(math.sqrt(1.0 + bn.eps))
                bn.bias.copy_(b if b is not None else torch.zeros_like(bn.bias))
            elif b is not None and conv.bias is not None:
                conv.bias.copy_(b)
    return model


def freeze_batchnorm(model: nn.Module) -> None:
    """Put every BatchNorm in eval mode (running statistics fixed; scale and shift still learn)."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()


def train(samples: list[Sample], minutes: float, seed: int = 0, batch: int = 16,
          lr: float = 3e-3, drawn_fraction: float = 0.05, log: bool = True,
          sim_roots: list[str] | None = None, checkpoint: str | Path | None = None,
          checkpoint_every_s: float = 300.0, full_every: int = 4,
          init_onnx: str | Path | None = None) -> PipeNet:
    """Train PipeNet for a wall-clock budget (AdamW, linear warm-up, cosine learning rate).

    ``sim_roots`` are rescanned every 50 steps for newly completed scene folders (so that
    training can start while the generator is still rendering); one step in ``full_every``
    uses whole frames, the others random ``CROP_HW`` windows; ``checkpoint`` is written
    every ``checkpoint_every_s`` seconds and resumed from when it exists. ``init_onnx``
    warm-starts from an exported model (:func:`init_from_onnx`) with frozen BatchNorm.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    grids = {}
    for hw in (INPUT_HW, CROP_HW):
        c_np, s_np = make_grid(hw, STRIDES)
        grids[hw] = (c_np, s_np, torch.from_numpy(c_np).float()[None],
                     torch.from_numpy(s_np).float()[None])
    model = PipeNet(len(CLASS_NAMES))
    if init_onnx is not None:
        init_from_onnx(model, init_onnx)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=5e-4)
    pool = prepare(samples)
    seen: set[Path] = set()
    step, spent = 0, 0.0
    ck = Path(checkpoint) if checkpoint is not None else None
    if ck is not None and ck.is_file():
        state = torch.load(ck, weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, spent = int(state["step"]), float(state["spent_s"])
        if log:
            print(f"resumed {ck} at step {step}, {spent:.0f} s", flush=True)
    t0 = time.monotonic() - spent
    t_ck = time.monotonic()
    budget = minutes * 60.0
    model.train()
    if init_onnx is not None:
        freeze_batchnorm(model)
    while (elapsed := time.monotonic() - t0) < budget:
        if sim_roots and step % 50 == 0:
            added = _scan(sim_roots, seen)
            pool += added
            if log and added:
                print(f"step {step}: +{len(added)} frames, {len(pool)} in the pool", flush=True)
        warm = min(1.0, (step + 1) / 100.0)
        for g in opt.param_groups:
            g["lr"] = lr * warm * 0.5 * (1.0 + math.cos(math.pi * elapsed / budget))
        picks = [drawn_sample(rng) if (not pool or rng.random() < drawn_fraction)
                 else pool[int(rng.integers(len(pool)))] for _ in range(batch)]
        picks = [prepare([p])[0] if p.tag == "drawn" else p for p in picks]
        hw = INPUT_HW if step % full_every == 0 else CROP_HW
        cells_np, strides_np, cells, strides = grids[hw]
        x, obj, cls, tbox, gt = to_batch(picks, rng, cells_np, strides_np, prepared=True,
                                         crop_hw=None if hw == INPUT_HW else hw)
        loss = detection_loss(model(x), obj, cls, tbox, gt, cells, strides)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        step += 1
        if log and step % 20 == 0:
            print(f"step {step} t={elapsed:.0f}s loss={loss.item():.3f}", flush=True)
        if ck is not None and time.monotonic() - t_ck > checkpoint_every_s:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step,
                        "spent_s": time.monotonic() - t0}, ck)
            t_ck = time.monotonic()
    model.eval()
    return model


def export_onnx(model: PipeNet, path: str | Path, meta: dict[str, str] | None = None) -> Path:
    """Export with a static (1, 3, H, W) input, opset 17, and the contract metadata."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = torch.zeros(1, 3, *INPUT_HW)
    with warnings.catch_warnings():  # the TorchScript exporter is deprecated, still exact
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(model.eval(), (x,), str(path), input_names=["images"],
                          output_names=["pred"], opset_version=17, dynamo=False)
    m = onnx.load(str(path))
    props = {"usm_layout": LAYOUT, "usm_strides": ",".join(map(str, STRIDES)),
             "usm_classes": ",".join(CLASS_NAMES), **(meta or {})}
    for k, v in props.items():
        m.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.save(m, str(path))
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="train PipeNet and export ONNX")
    ap.add_argument("--sim", action="append", default=[], help="sim export folder (repeatable)")
    ap.add_argument("--sim-rgb", action="store_true", help="sim PNGs hold RGB, not BGR")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", required=True, help="output .onnx")
    ap.add_argument("--gen", action="append", default=[],
                    help="simgen output folder, rescanned for new scenes (repeatable)")
    ap.add_argument("--checkpoint", default=None, help="checkpoint file (resumed if present)")
    ap.add_argument("--drawn-fraction", type=float, default=0.05)
    ap.add_argument("--init-onnx", default=None,
                    help="warm-start from an exported model (BatchNorm frozen)")
    ap.add_argument("--lr", type=float, default=3e-3)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    samples = [s for root in args.sim for s in load_yolo_export(root, args.sim_rgb)]
    print(f"{len(samples)} simulator samples", flush=True)
    model = train(samples, args.minutes, args.seed, drawn_fraction=args.drawn_fraction,
                  sim_roots=args.gen, checkpoint=args.checkpoint, lr=args.lr,
                  init_onnx=args.init_onnx)
    meta = {"usm_train": json.dumps({"seed": args.seed, "minutes": args.minutes,
                                     "sim_samples": len(samples), "sim_roots": args.sim,
                                     "gen_roots": args.gen})}
    export_onnx(model, args.out, meta)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
