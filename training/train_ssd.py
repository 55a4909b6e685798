#!/usr/bin/env python3
"""Trains the SSD fingertip detector on labelled RGB images (Pascal VOC XML) and exports it to ONNX.

The contract with the Rust side (src/vision/; summarised in
models/fingertip_ssd.md): one input "image" float32 [1, 3, H, W] (NCHW,
RGB, value = (u8 / 255 - mean[c]) / std[c]), two outputs "boxes" [1, A, 4]
(raw center-size deltas, variances 0.1, 0.1, 0.2, 0.2) and "scores" [1, A, C]
(raw logits, class 0 = background); anchors listed in the card.

Data: folders of images with labelImg's Pascal VOC XML beside them (as
`handover sim images` writes them: DIR/images/NAME.png + NAME.xml, plus
DIR/index.csv naming each frame's subject; a lab's labelImg folder trains the
same way, held-out images then chosen by file name). Training uses the
--train folders (one, or several separated by commas: a mixed set, e.g. two
hand looks) except the --val-subjects (model selection); --eval (subjects
never trained on) and each --extra-eval NAME=DIR are only scored.
--score-only MODEL.onnx scores an exported model (ONNX Runtime) on --eval and
the --extra-eval sets without training.

Network (tract-friendly: Conv, BatchNorm folded into Conv at export, ReLU,
Add, Resize (nearest, integer scale), Slice, Transpose, Reshape, Concat): a 16..128-channel depthwise-separable
backbone (4x4 stride-4 stem, 24..128 channels) at the camera's own 320x180 (no resize), a light top-down path
(1x1 lateral convs, nearest 2x upsampling, Slice, Add) and SSDLite heads (depthwise 3x3 + pointwise) on four
feature maps, strides 4, 8, 16 and 32.

Deterministic on one machine: seeded, two threads at most.
Run: training/make_models.sh (it generates the data first).
"""

import argparse
import base64
import csv
import glob
import hashlib
import json
import math
import os
import platform
import shlex
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import nn

from voc import CLASSES, find_image, read_voc  # noqa: E402  (training/voc.py, no torch)

VARIANCES = [0.1, 0.1, 0.2, 0.2]
MEAN = [0.5, 0.5, 0.5]  # exact in float32: the Rust side reproduces the input bit for bit
STD = [0.25, 0.25, 0.25]
OPSET = 17
NMS_IOU = 0.45
GOLDEN_SCORE = 0.5
EVAL_SCORE = 0.01  # for AP: the whole precision/recall curve
TOP_K = 200

# Anchors per feature map, (w, h) in pixels of the 320x180 input, centred on the cell, or
# (w, h, dx, dy) shifted by (dx, dy) px from the cell's centre.
# stride 4: small fingertips, 4..12 px (far fingers side-on are about 10x6 px; a 6-px box
# needs an anchor within 2 px to reach IoU 0.5, which an 8-px grid cannot give)
# stride 8: fingertips, 9..26 px
# stride 16: close fingertips, far / small objects
# stride 32: the object (about 60..85 x 130..180, often cut by the image's top or bottom)
ANCHOR_SIZES = [
    [(6, 5), (10, 6), (6, 10), (9, 9)],
    [(14, 9), (12, 12), (16, 16), (21, 20), (16, 10), (11, 16)],
    [(30, 30), (44, 44), (28, 56), (40, 90), (64, 64)],
    [(56, 112), (64, 150), (76, 176), (50, 176), (96, 176), (120, 120)],
]
STRIDES = [4, 8, 16, 32]


# ---------------------------------------------------------------- data

def load_set(folder, width, height):
    """All labelled images under folder: uint8 [N, H, W, 3], boxes normalised (0..1), names, subjects."""
    subjects = {}
    index = os.path.join(folder, "index.csv")
    if os.path.isfile(index):
        with open(index) as f:
            for r in csv.DictReader(f):
                subjects[r["name"]] = r.get("subject", "")
    xmls = sorted(glob.glob(os.path.join(folder, "**", "*.xml"), recursive=True))
    if not xmls:
        sys.exit(f"{folder}: no Pascal VOC .xml files")
    imgs, targets, names, subj = [], [], [], []
    for x in xmls:
        fname, w, h, boxes, labels, diff = read_voc(x)
        path = find_image(x, fname)
        if path is None:
            print(f"warning: {x}: image {fname!r} not found, skipped", file=sys.stderr)
            continue
        im = Image.open(path).convert("RGB")
        iw, ih = im.size
        w, h = (w or iw), (h or ih)
        if (iw, ih) != (width, height):
            im = im.resize((width, height), Image.BILINEAR)
        imgs.append(np.asarray(im, np.uint8))
        nb = boxes / np.array([w, h, w, h], np.float32)
        targets.append((np.clip(nb, 0, 1), labels, diff))
        name = os.path.splitext(os.path.basename(x))[0]
        names.append(name)
        subj.append(subjects.get(name, ""))
    return np.stack(imgs), targets, names, np.array(subj)


def load_sets(folders, width, height):
    """load_set over comma-separated folders (a mixed set). With several, each name gets its folder's
    index ("0/NAME", "1/NAME"): two renders of the same trials share frame names."""
    parts = [load_set(f, width, height) for f in folders.split(",")]
    if len(parts) == 1:
        return parts[0]
    return (np.concatenate([p[0] for p in parts]), [t for p in parts for t in p[1]],
            [f"{k}/{n}" for k, p in enumerate(parts) for n in p[2]], np.concatenate([p[3] for p in parts]))


# ---------------------------------------------------------------- network

def conv_bn(cin, cout, k=3, s=1, groups=1):
    return [nn.Conv2d(cin, cout, k, s, k // 2 if k % 2 else 0, groups=groups, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


def dw_sep(cin, cout, s=1):
    return conv_bn(cin, cin, 3, s, groups=cin) + conv_bn(cin, cout, 1)


class Head(nn.Module):
    """SSDLite head: depthwise 3x3 + BN + ReLU, then 1x1 convs to k*4 deltas and k*C logits."""

    def __init__(self, c, k, num_classes):
        super().__init__()
        self.dw = nn.Sequential(*conv_bn(c, c, 3, 1, groups=c))
        self.loc = nn.Conv2d(c, k * 4, 1)
        self.conf = nn.Conv2d(c, k * num_classes, 1)
        self.num_classes = num_classes

    def forward(self, x):
        n = int(x.shape[0])
        y = self.dw(x)
        loc = self.loc(y).permute(0, 2, 3, 1).reshape(n, -1, 4)
        conf = self.conf(y).permute(0, 2, 3, 1).reshape(n, -1, self.num_classes)
        return loc, conf


class FingertipSSD(nn.Module):
    def __init__(self, num_classes=len(CLASSES), width=1.0):
        super().__init__()
        c = [int(round(v * width)) for v in (24, 32, 48, 64, 96, 128)]
        self.stage4 = nn.Sequential(
            *conv_bn(3, c[0], 4, 4),  # /4: a 4x4 "patchify" stem (no padding: 320x180 -> 80x45)
            *dw_sep(c[0], c[1], 1),
        )
        self.stage8 = nn.Sequential(*dw_sep(c[1], c[2], 2), *dw_sep(c[2], c[3], 1), *dw_sep(c[3], c[3], 1),
                                    *dw_sep(c[3], c[3], 1))
        self.stage16 = nn.Sequential(*dw_sep(c[3], c[4], 2), *dw_sep(c[4], c[4], 1), *dw_sep(c[4], c[4], 1))
        self.stage32 = nn.Sequential(*dw_sep(c[4], c[5], 2), *dw_sep(c[5], c[5], 1))
        # Top-down (FPN-like, light): the coarser map, projected by a 1x1 conv, upsampled 2x
        # (nearest) and added to the finer one, gives the small-tip heads the context that
        # tells a thumb from a finger; a depthwise-separable block smooths the stride-4 sum.
        self.lat8 = nn.Sequential(*conv_bn(c[4], c[3], 1))
        self.lat4 = nn.Sequential(*conv_bn(c[3], c[1], 1))
        self.smooth4 = nn.Sequential(*dw_sep(c[1], c[2], 1))
        ks = [len(s) for s in ANCHOR_SIZES]
        self.heads = nn.ModuleList([Head(c[2], ks[0], num_classes), Head(c[3], ks[1], num_classes),
                                    Head(c[4], ks[2], num_classes), Head(c[5], ks[3], num_classes)])

    @staticmethod
    def up_to(x, like):
        # An exact 2x (a Resize with integer scales, the same in torch, ONNX Runtime and
        # tract), then cut to the finer map's size (45 rows at stride 4 -> 23 at stride 8).
        y = F.interpolate(x, scale_factor=2.0, mode="nearest")
        return y[:, :, : like.shape[2], : like.shape[3]]

    def features(self, x):
        f4 = self.stage4(x)
        f8 = self.stage8(f4)
        f16 = self.stage16(f8)
        f32 = self.stage32(f16)
        p8 = f8 + self.up_to(self.lat8(f16), f8)
        p4 = self.smooth4(f4 + self.up_to(self.lat4(p8), f4))
        return p4, p8, f16, f32

    def forward(self, x):
        outs = [h(f) for h, f in zip(self.heads, self.features(x))]
        return torch.cat([o[0] for o in outs], 1), torch.cat([o[1] for o in outs], 1)


def init_from_onnx(net, path):
    """Fine-tuning from a trained model (--init): the ONNX file's Conv
    weights and biases into net's convolutions, in order (the export folds
    each BatchNorm into the Conv before it, so each BatchNorm becomes the
    identity: scale 1, shift = the folded bias, mean 0, variance 1 - eps).
    Those BatchNorms then stay frozen (eval mode) while fine-tuning: batch
    statistics would undo the folded scales. Returns the file's sha256."""
    import onnx
    from onnx import numpy_helper

    m = onnx.load(path)
    inits = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    consts = {n.output[0]: numpy_helper.to_array(n.attribute[0].t) for n in m.graph.node
              if n.op_type == "Constant" and n.attribute and n.attribute[0].name == "value"}
    value = lambda name: inits[name] if name in inits else consts[name]
    onnx_convs = [n for n in m.graph.node if n.op_type == "Conv"]
    mods = list(net.modules())
    convs = [(k, mod) for k, mod in enumerate(mods) if isinstance(mod, nn.Conv2d)]
    if len(convs) != len(onnx_convs):
        sys.exit(f"--init {path}: {len(onnx_convs)} convolutions, this network has {len(convs)}")
    with torch.no_grad():
        for (k, conv), node in zip(convs, onnx_convs):
            w = torch.from_numpy(value(node.input[1]).copy())
            b = torch.from_numpy(value(node.input[2]).copy()) if len(node.input) > 2 else torch.zeros(w.shape[0])
            if tuple(w.shape) != tuple(conv.weight.shape):
                sys.exit(f"--init {path}: Conv {node.name} is {tuple(w.shape)}, this network's {tuple(conv.weight.shape)}")
            conv.weight.copy_(w)
            bn = mods[k + 1] if k + 1 < len(mods) and isinstance(mods[k + 1], nn.BatchNorm2d) else None
            if bn is not None:
                bn.weight.fill_(1.0)
                bn.bias.copy_(b)
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
            elif conv.bias is not None:
                conv.bias.copy_(b)
            else:
                sys.exit(f"--init {path}: Conv {node.name} has a bias this network has no place for")
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def freeze_batchnorm(net):
    for mod in net.modules():
        if isinstance(mod, nn.BatchNorm2d):
            mod.eval()


class Exported(nn.Module):
    """What ships: raw deltas and raw logits, batch 1, in eval mode."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, image):
        return self.net(image)


def feature_sizes(net, h, w):
    with torch.no_grad():
        return [tuple(f.shape[2:]) for f in net.eval().features(torch.zeros(1, 3, h, w))]


def make_anchors(fsizes, h, w):
    """[A, 4] (cx, cy, w, h) normalised, in output order: map, row, column, anchor."""
    out = []
    for (fh, fw), sizes in zip(fsizes, ANCHOR_SIZES):
        for i in range(fh):
            for j in range(fw):
                for a in sizes:
                    aw, ah, dx, dy = (tuple(a) + (0, 0))[:4]
                    out.append([(j + 0.5) / fw + dx / w, (i + 0.5) / fh + dy / h, aw / w, ah / h])
    return np.array(out, np.float32)


def count_macs(net, h, w):
    macs = 0

    def hook(m, inp, out):
        nonlocal macs
        if isinstance(m, nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
            macs += out.numel() * k

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        net.eval()(torch.zeros(1, 3, h, w))
    for x in hs:
        x.remove()
    return macs


# ---------------------------------------------------------------- boxes

def cxcy_to_xyxy(a):
    return torch.cat([a[..., :2] - a[..., 2:] / 2, a[..., :2] + a[..., 2:] / 2], -1)


def box_iou(a, b):  # a [..., G, 4], b [A, 4] xyxy -> [..., G, A]
    lt = torch.maximum(a[..., :, None, :2], b[None, :, :2])
    rb = torch.minimum(a[..., :, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[..., :, None] + area_b[None, :] - inter + 1e-9)


def encode(gt_xyxy, anchors):  # [..., A, 4] targets
    v = VARIANCES
    cxcy = (gt_xyxy[..., :2] + gt_xyxy[..., 2:]) / 2
    wh = (gt_xyxy[..., 2:] - gt_xyxy[..., :2]).clamp(min=1e-6)
    d_xy = (cxcy - anchors[:, :2]) / (anchors[:, 2:] * torch.tensor(v[:2]))
    d_wh = torch.log(wh / anchors[:, 2:]) / torch.tensor(v[2:])
    return torch.cat([d_xy, d_wh], -1)


def match(gt, gl, valid, anchors_xyxy, anchors_cs, threshold=0.5):
    """gt [B, G, 4] xyxy, gl [B, G] labels, valid [B, G] -> loc targets [B, A, 4], labels [B, A]."""
    B, G, _ = gt.shape
    iou = box_iou(gt, anchors_xyxy)  # B G A
    iou = torch.where(valid[:, :, None], iou, torch.full_like(iou, -1.0))
    best_gt_iou, best_gt = iou.max(1)  # B A
    best_anchor = iou.argmax(2)  # B G
    for g in range(G):  # every real box keeps its best anchor
        b_idx = torch.nonzero(valid[:, g]).flatten()
        a_idx = best_anchor[b_idx, g]
        best_gt[b_idx, a_idx] = g
        best_gt_iou[b_idx, a_idx] = 2.0
    labels = torch.gather(gl, 1, best_gt)
    labels[best_gt_iou < threshold] = 0
    matched = torch.gather(gt, 1, best_gt[:, :, None].expand(-1, -1, 4))
    return encode(matched, anchors_cs), labels


def multibox_loss(loc, conf, loc_t, labels, neg_pos=3):
    pos = labels > 0
    n_pos = pos.sum(1, keepdim=True)
    loss_l = F.smooth_l1_loss(loc[pos], loc_t[pos], reduction="sum")
    ce = F.cross_entropy(conf.reshape(-1, conf.shape[-1]), labels.reshape(-1), reduction="none",
                         ignore_index=IGNORE).view(labels.shape)
    with torch.no_grad():  # hard negatives: the 3 x positives highest-loss background anchors per image
        neg_ce = ce.clone()
        neg_ce[labels != 0] = -1.0
        rank = neg_ce.argsort(1, descending=True).argsort(1)
        neg = (rank < (neg_pos * n_pos).clamp(min=neg_pos)) & (labels == 0)  # a few negatives on empty images
    loss_c = ce[pos | neg].sum()
    n = max(1, int(n_pos.sum()))
    return loss_l / n, loss_c / n


# ---------------------------------------------------------------- augmentation

def augment(x_u8, targets, gen, flip_p=0.5):
    """x_u8 uint8 [B, H, W, 3] -> normalised float [B, 3, H, W] and per-image (boxes, labels) normalised."""
    B, H, W, _ = x_u8.shape
    x = torch.from_numpy(x_u8).permute(0, 3, 1, 2).float() / 255.0

    def u(lo, hi, *shape):
        return torch.rand(*shape, generator=gen) * (hi - lo) + lo

    # photometric: white balance (hue-ish), saturation, contrast, brightness, noise
    x = x * u(0.85, 1.15, B, 3, 1, 1)
    gray = x.mean(1, keepdim=True)
    x = gray + (x - gray) * u(0.6, 1.4, B, 1, 1, 1)
    m = x.mean((1, 2, 3), keepdim=True)
    x = m + (x - m) * u(0.65, 1.35, B, 1, 1, 1) + u(-0.15, 0.15, B, 1, 1, 1)
    x = x + torch.randn(x.shape, generator=gen) * u(0.0, 0.04, B, 1, 1, 1)
    x = x.clamp(0, 1)
    x = (x - torch.tensor(MEAN)[None, :, None, None]) / torch.tensor(STD)[None, :, None, None]

    # geometric: scale (zoom in / out), translation, horizontal flip; out-of-image = mean grey (0)
    s = torch.exp(u(math.log(0.8), math.log(1.45), B))
    sx = s * torch.exp(u(-0.08, 0.08, B))
    sy = s * torch.exp(u(-0.08, 0.08, B))
    flip = torch.rand(B, generator=gen) < flip_p
    tx = u(-1, 1, B) * (1 - 1 / sx).abs()
    ty = u(-1, 1, B) * (1 - 1 / sy).abs()
    ax = torch.where(flip, -1 / sx, 1 / sx)
    ay = 1 / sy
    theta = torch.zeros(B, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = ax, tx, ay, ty
    grid = F.affine_grid(theta, (B, 3, H, W), align_corners=False)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)

    out = []
    for b, (boxes, labels, difficult) in enumerate(targets):
        if len(boxes) == 0:
            out.append((np.zeros((0, 4), np.float32), np.zeros(0, np.int64), np.zeros(0, bool)))
            continue
        p = boxes * 2 - 1  # to [-1, 1]; input = a * output + t  =>  output = (input - t) / a
        X = (p[:, [0, 2]] - float(tx[b])) / float(ax[b])
        Y = (p[:, [1, 3]] - float(ty[b])) / float(ay[b])
        X.sort(1)
        nb = np.stack([X[:, 0], Y[:, 0], X[:, 1], Y[:, 1]], 1)
        area = (nb[:, 2] - nb[:, 0]) * (nb[:, 3] - nb[:, 1])
        cb = np.clip(nb, -1, 1)
        carea = (cb[:, 2] - cb[:, 0]).clip(0) * (cb[:, 3] - cb[:, 1]).clip(0)
        wpx = (cb[:, 2] - cb[:, 0]) * W / 2
        hpx = (cb[:, 3] - cb[:, 1]) * H / 2
        keep = (carea >= 0.45 * area) & (wpx >= 3) & (hpx >= 3)
        out.append(((cb[keep] + 1) / 2, labels[keep], difficult[keep]))
    return x, out


def normalise_u8(x_u8):
    """uint8 [B, H, W, 3] -> float32 [B, 3, H, W]: (u8 / 255 - mean) / std in float32 (the card's formula)."""
    x = x_u8.astype(np.float32) / np.float32(255.0)
    x = (x - np.array(MEAN, np.float32)) / np.array(STD, np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


IGNORE = -1  # an anchor's label that neither a positive nor a negative loss sees


def batch_targets(tlist, anchors_xyxy, anchors_cs, threshold):
    """Matches the boxes that count; background anchors on a difficult box (VOC's "difficult":
    substantially occluded) are IGNORE, so the net is neither taught to find nor to miss it."""
    G = max(1, max(len(b) for b, _, _ in tlist))
    B = len(tlist)
    gt = torch.zeros(B, G, 4)
    gt[..., 2:] = 1e-3
    gl = torch.zeros(B, G, dtype=torch.int64)
    valid = torch.zeros(B, G, dtype=torch.bool)
    hard = torch.zeros(B, G, dtype=torch.bool)
    for i, (b, l, d) in enumerate(tlist):
        if len(b):
            gt[i, : len(b)] = torch.from_numpy(b)
            gl[i, : len(b)] = torch.from_numpy(l)
            valid[i, : len(b)] = torch.from_numpy(~d)
            hard[i, : len(b)] = torch.from_numpy(d)
    loc_t, labels = match(gt, gl, valid, anchors_xyxy, anchors_cs, threshold)
    if hard.any():
        iou = box_iou(gt, anchors_xyxy).masked_fill(~hard[:, :, None], 0.0).amax(1)  # B A
        labels[(labels == 0) & (iou >= 0.3)] = IGNORE
    return loc_t, labels


# ---------------------------------------------------------------- decoding and metrics (reference for Rust)

def decode(deltas, anchors):
    """The contract's center_size decoding: [A, 4] deltas -> [A, 4] xyxy normalised."""
    v = np.array(VARIANCES, np.float32)
    cx = anchors[:, 0] + deltas[:, 0] * v[0] * anchors[:, 2]
    cy = anchors[:, 1] + deltas[:, 1] * v[1] * anchors[:, 3]
    w = anchors[:, 2] * np.exp(deltas[:, 2] * v[2])
    h = anchors[:, 3] * np.exp(deltas[:, 3] * v[3])
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)


def nms(boxes, scores, iou_thr):
    order = np.argsort(-scores, kind="stable")
    keep = []
    while len(order):
        i = order[0]
        keep.append(i)
        rest = order[1:]
        lt = np.maximum(boxes[i, :2], boxes[rest, :2])
        rb = np.minimum(boxes[i, 2:], boxes[rest, 2:])
        inter = np.clip(rb - lt, 0, None).prod(1)
        ai = (boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
        ar = (boxes[rest, 2] - boxes[rest, 0]) * (boxes[rest, 3] - boxes[rest, 1])
        order = rest[inter / (ai + ar - inter + 1e-12) <= iou_thr]
    return keep


def detect(deltas, logits, anchors, score_thr, src_w, src_h, top_k=TOP_K):
    """Softmax, per-class score threshold and NMS (IoU 0.45): [(class, score, [x0, y0, x1, y1] px)]."""
    z = logits - logits.max(1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(1, keepdims=True)
    boxes = decode(deltas, anchors) * np.array([src_w, src_h, src_w, src_h], np.float32)
    dets = []
    for c in range(1, p.shape[1]):
        idx = np.flatnonzero(p[:, c] >= score_thr)
        if len(idx) == 0:
            continue
        idx = idx[np.argsort(-p[idx, c], kind="stable")[:top_k]]
        for k in nms(boxes[idx], p[idx, c], NMS_IOU):
            dets.append((c, float(p[idx[k], c]), boxes[idx[k]].tolist()))
    dets.sort(key=lambda d: -d[1])
    return dets


def iou_1n(b, bs):
    lt = np.maximum(b[:2], bs[:, :2])
    rb = np.minimum(b[2:], bs[:, 2:])
    inter = np.clip(rb - lt, 0, None).prod(1)
    return inter / ((b[2] - b[0]) * (b[3] - b[1]) + (bs[:, 2] - bs[:, 0]) * (bs[:, 3] - bs[:, 1]) - inter)


def voc_ap(all_dets, targets, src_w, src_h, iou_thr):
    """VOC-style (all-point interpolated) AP per class that has a box; difficult boxes neither count nor penalise."""
    scale = np.array([src_w, src_h, src_w, src_h], np.float32)
    aps = {}
    for c in range(1, len(CLASSES)):
        gts = {}
        npos = 0
        for i, (b, l, d) in enumerate(targets):
            sel = l == c
            gts[i] = (b[sel] * scale, d[sel], np.zeros(sel.sum(), bool))
            npos += int((~d[sel]).sum())
        if npos == 0:  # no box of the class (an object-free set): no AP, its false alarms are counted apart
            continue
        cand = [(s, i, np.array(bx)) for i, dets in enumerate(all_dets) for (k, s, bx) in dets if k == c]
        cand.sort(key=lambda t: -t[0])
        tp = np.zeros(len(cand))
        fp = np.zeros(len(cand))
        for n, (s, i, bx) in enumerate(cand):
            g, diff, used = gts[i]
            if len(g) == 0:
                fp[n] = 1
                continue
            ious = iou_1n(bx, g)
            j = int(ious.argmax())
            if ious[j] >= iou_thr:
                if diff[j]:
                    continue
                if not used[j]:
                    used[j] = True
                    tp[n] = 1
                else:
                    fp[n] = 1
            else:
                fp[n] = 1
        tp, fp = np.cumsum(tp), np.cumsum(fp)
        rec = tp / max(1, npos)
        prec = tp / np.maximum(tp + fp, 1e-12)
        mrec = np.concatenate([[0.0], rec, [1.0]])
        mpre = np.concatenate([[0.0], prec, [0.0]])
        for k in range(len(mpre) - 2, -1, -1):
            mpre[k] = max(mpre[k], mpre[k + 1])
        k = np.flatnonzero(mrec[1:] != mrec[:-1])
        aps[CLASSES[c]] = float(((mrec[k + 1] - mrec[k]) * mpre[k + 1]).sum())
    return aps


def run_torch(net, x_u8, batch=64):
    net.eval()
    locs, confs = [], []
    with torch.no_grad():
        for i in range(0, len(x_u8), batch):
            l, c = net(torch.from_numpy(normalise_u8(x_u8[i : i + batch])))
            locs.append(l.numpy())
            confs.append(c.numpy())
    return np.concatenate(locs), np.concatenate(confs)


def run_onnx(sess, x_u8):
    """The exported model (batch 1) in ONNX Runtime: raw deltas [N, A, 4] and logits [N, A, C]."""
    outs = [sess.run(None, {"image": normalise_u8(x_u8[i : i + 1])}) for i in range(len(x_u8))]
    return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])


def evaluate(net, x_u8, targets, anchors, src_w, src_h, run=run_torch):
    locs, confs = run(net, x_u8)
    dets = [detect(l, c, anchors, EVAL_SCORE, src_w, src_h) for l, c in zip(locs, confs)]
    res = {}
    for thr, key in ((0.5, "mAP@0.5"), (0.7, "mAP@0.7")):
        ap = voc_ap(dets, targets, src_w, src_h, thr)
        res[key] = {"mean": float(np.mean(list(ap.values()))), **ap}
    # the same with the difficult boxes counted as any other (to see what VOC's convention leaves out)
    every = [(b, l, np.zeros_like(d)) for b, l, d in targets]
    ap = voc_ap(dets, every, src_w, src_h, 0.5)
    res["mAP@0.5_difficult_counted"] = {"mean": float(np.mean(list(ap.values()))), **ap}
    res["difficult_boxes"] = {CLASSES[c]: int(sum((d[l == c]).sum() for _, l, d in targets)) for c in range(1, len(CLASSES))}
    # operating point of the controller (score >= 0.5): recall and precision at IoU 0.5 (VOC's rule: a
    # detection of a difficult box is neither right nor wrong)
    scale = np.array([src_w, src_h, src_w, src_h], np.float32)
    op = {}
    for c in range(1, len(CLASSES)):
        tp = fp = npos = 0
        for d, (b, l, diff) in zip(dets, targets):
            g = b[l == c] * scale
            gd = diff[l == c]
            npos += int((~gd).sum())
            used = np.zeros(len(g), bool)
            for k, s, bx in d:
                if k != c or s < GOLDEN_SCORE:
                    continue
                if len(g):
                    ious = iou_1n(np.array(bx), g)
                    j = int(ious.argmax())
                    if ious[j] >= 0.5 and gd[j]:
                        continue
                    if ious[j] >= 0.5 and not used[j]:
                        used[j] = True
                        tp += 1
                        continue
                fp += 1
        op[CLASSES[c]] = {"recall": tp / max(1, npos), "precision": tp / max(1, tp + fp), "boxes": npos}
    res["at_score_0.5_iou_0.5"] = op
    res["images"] = int(len(x_u8))
    # frames with no object in them (sim images --without-object): an object box there is a phantom
    free = [i for i, (_, l, _) in enumerate(targets) if not (l == CLASSES.index("object")).any()]
    if free:
        top = [max([s for k, s, _ in dets[i] if k == CLASSES.index("object")], default=0.0) for i in free]
        res["object_free"] = {"images": len(free), "object_box_at_0.5": int(sum(t >= GOLDEN_SCORE for t in top)),
                              "max_object_score": float(max(top))}
    return res


def blank_frames(sess, anchors, width, height):
    """The exported model on uniform frames (black, grey, white): the highest score of each class.
    Nothing is in them; the controller trusts an object box to measure fingertips against."""
    out = {}
    for name, v in (("black", 0), ("grey", 128), ("white", 255)):
        x = np.full((1, height, width, 3), v, np.uint8)
        _, logits = run_onnx(sess, x)
        p = torch.softmax(torch.from_numpy(logits[0]), -1).numpy()
        out[name] = {c: round(float(p[:, k].max()), 4) for k, c in enumerate(CLASSES) if k}
    return out


def summary(name, r):
    """One line of a set's scores: mAP@0.5 and @0.7 per class, and with the difficult boxes counted."""
    def per_class(m):
        return f"{m['mean']:.4f} (" + ", ".join(f"{c} {m[c]:.4f}" for c in CLASSES[1:] if c in m) + ")"
    free = r.get("object_free")
    free = (f"; {free['object_box_at_0.5']} of {free['images']} object-free images with an object box "
            f"(max score {free['max_object_score']:.3f})") if free else ""
    return (f"{name}: {r['images']} images, mAP@0.5 {per_class(r['mAP@0.5'])}, mAP@0.7 {per_class(r['mAP@0.7'])}; "
            f"difficult boxes {json.dumps(r['difficult_boxes'])}, "
            f"counted: mAP@0.5 {per_class(r['mAP@0.5_difficult_counted'])}{free}")


def score_only(a, extra):
    """--score-only: an exported model on --eval and the --extra-eval sets, no training (anchors from the
    card beside the .onnx, or this script's layout without one); the scores as a JSON line last."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = min(2, a.threads)
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(a.score_only, so, providers=["CPUExecutionProvider"])
    card = os.path.splitext(a.score_only)[0] + ".json"
    if os.path.isfile(card):
        with open(card) as f:
            anchors = np.array(json.load(f)["anchors"], np.float32)
    else:
        anchors = make_anchors(feature_sizes(FingertipSSD(), a.height, a.width), a.height, a.width)
    shapes = [o.shape for o in sess.get_outputs()]
    if shapes != [[1, len(anchors), 4], [1, len(anchors), len(CLASSES)]]:
        sys.exit(f"{a.score_only}: outputs {shapes}, expected {len(anchors)} anchors and {len(CLASSES)} classes")
    report = {}
    for name, folder in [("evaluation_subjects", a.eval)] + extra:
        xs, ts, _, _ = load_set(folder, a.width, a.height)
        report[name] = evaluate(sess, xs, ts, anchors, 320, 180, run=run_onnx)
        print(summary(name, report[name]), flush=True)
    blank = blank_frames(sess, anchors, a.width, a.height)
    print(f"blank frames, highest score per class: {json.dumps(blank)}", flush=True)
    sha = hashlib.sha256(open(a.score_only, "rb").read()).hexdigest()
    print(json.dumps({"model": os.path.relpath(a.score_only), "sha256": sha, "onnxruntime": ort.__version__,
                      "sets": {n: os.path.relpath(f) for n, f in [("evaluation_subjects", a.eval)] + extra},
                      "metrics": report, "blank_frames": blank}))


# ---------------------------------------------------------------- main

def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", help="image set folder (VOC XML beside the images); several, comma-separated, "
                    "make a mixed set")
    ap.add_argument("--eval", required=True, help="evaluation image set (scored only)")
    ap.add_argument("--extra-eval", action="append", default=[], metavar="NAME=DIR",
                    help="another evaluation image set, scored with the final model, in the card's metrics as NAME")
    ap.add_argument("--out", help="models/NAME.onnx")
    ap.add_argument("--golden", help="tests/fixtures/NAME_golden.json")
    ap.add_argument("--score-only", metavar="MODEL.onnx",
                    help="no training: score this exported model on --eval and each --extra-eval")
    ap.add_argument("--val-subjects", default="collection-08,collection-09")
    ap.add_argument("--val-fraction", type=float, default=0.15, help="without subjects: held-out share by name")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=4e-3)
    ap.add_argument("--flip", type=float, default=0.5, help="horizontal flip probability")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--match-iou", type=float, default=0.4, help="anchor-box IoU that makes an anchor positive")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1 or 2; 1 is faster on a busy machine)")
    ap.add_argument("--val-every", type=int, default=3, help="epochs between held-out mAP checks")
    ap.add_argument("--command", default="", help="the command that made the data (for the card)")
    ap.add_argument("--init", metavar="MODEL.onnx", default=None,
                    help="fine-tune from this trained model (its weights; BatchNorms frozen) instead of from scratch")
    a = ap.parse_args()
    extra = [tuple(s.split("=", 1)) for s in a.extra_eval]
    for spec, e in zip(a.extra_eval, extra):
        if len(e) != 2 or not e[0] or e[0] in ("held_out_collection_subjects", "evaluation_subjects"):
            ap.error(f"--extra-eval {spec}: NAME=DIR, NAME not held_out_collection_subjects or evaluation_subjects")
        if not os.path.isdir(e[1]):
            ap.error(f"--extra-eval {spec}: {e[1]} is not a folder")
    if a.score_only:
        return score_only(a, extra)
    missing = [f"--{k}" for k in ("train", "out", "golden") if not getattr(a, k)]
    if missing:
        ap.error("the following arguments are required: " + ", ".join(missing))

    torch.manual_seed(a.seed)
    np.random.seed(a.seed)
    torch.set_num_threads(min(2, a.threads))
    t0 = time.time()
    W, H = a.width, a.height

    x, targets, names, subject = load_sets(a.train, W, H)
    ex, etargets, enames, _ = load_set(a.eval, W, H)
    val_subjects = set(a.val_subjects.split(",")) if a.val_subjects else set()
    if (subject != "").all() and val_subjects:
        val = np.isin(subject, list(val_subjects))
    else:  # a lab's labelImg folder: held-out images by a hash of the file name
        # (by the bare name: a frame's other look, in another --train folder, stays on its side)
        val = np.array([int(hashlib.sha256(n.split("/")[-1].encode()).hexdigest()[:8], 16) / 2**32 < a.val_fraction
                        for n in names])
        val_subjects = set()
    if not val.any() or val.all():
        sys.exit("held-out split: must hold out some but not all images")
    ti = np.flatnonzero(~val)
    vi = np.flatnonzero(val)
    src_w, src_h = 320, 180
    print(f"data: {len(ti)} training, {len(vi)} held-out, {len(ex)} evaluation images ({time.time() - t0:.0f} s)")

    net = FingertipSSD()
    init_sha = init_from_onnx(net, a.init) if a.init else None
    cl = torch.channels_last  # much faster depthwise convolutions on the CPU
    fsizes = feature_sizes(net, H, W)
    anchors = make_anchors(fsizes, H, W)
    anchors_cs = torch.from_numpy(anchors)
    anchors_xyxy = cxcy_to_xyxy(anchors_cs)
    params = sum(p.numel() for p in net.parameters())
    macs = count_macs(net, H, W)
    print(f"net: {params} parameters, {macs / 1e6:.1f} M multiply-adds, feature maps {fsizes}, {len(anchors)} anchors")

    # anchor coverage: share of training boxes whose best anchor has IoU >= 0.5
    cov = {}
    for c in range(1, len(CLASSES)):
        bs = np.concatenate([b[l == c] for b, l, _ in targets])
        if len(bs):
            best = box_iou(torch.from_numpy(bs)[None], anchors_xyxy)[0].max(1).values.numpy()
            cov[CLASSES[c]] = {"boxes": int(len(bs)), "best_anchor_iou_ge_0.5": float((best >= 0.5).mean()),
                               "best_anchor_iou_ge_match": float((best >= a.match_iou).mean()),
                               "median_best_iou": float(np.median(best))}
    print(f"anchor coverage: {cov}")

    net = net.to(memory_format=cl)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=5e-4)
    steps = a.epochs * math.ceil(len(ti) / a.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=steps, pct_start=0.15)
    gen = torch.Generator().manual_seed(a.seed)
    vtargets = [targets[i] for i in vi]
    vsub = vi[:: max(1, len(vi) // 300)]  # model selection on at most ~300 held-out images
    vsub_t = [targets[i] for i in vsub]
    best = (-1.0, None, 0)
    for epoch in range(a.epochs):
        net.train()
        if init_sha:
            freeze_batchnorm(net)
        perm = torch.randperm(len(ti), generator=gen).numpy()
        tl = tc = 0.0
        te = time.time()
        for i in range(0, len(ti), a.batch):
            idx = ti[perm[i : i + a.batch]]
            xb, tb = augment(x[idx], [targets[k] for k in idx], gen, a.flip)
            loc_t, lab = batch_targets(tb, anchors_xyxy, anchors_cs, a.match_iou)
            loc, conf = net(xb.contiguous(memory_format=cl))
            ll, lc = multibox_loss(loc, conf, loc_t, lab)
            loss = ll + lc
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tl += ll.item() * len(idx)
            tc += lc.item() * len(idx)
        msg = (f"epoch {epoch + 1:2d}/{a.epochs}: loc {tl / len(ti):.3f} conf {tc / len(ti):.3f} "
               f"({time.time() - te:.0f} s)")
        if (epoch + 1) % a.val_every == 0 or epoch + 1 == a.epochs:
            r = evaluate(net, x[vsub], vsub_t, anchors, src_w, src_h)
            score = r["mAP@0.5"]["mean"] + r["mAP@0.7"]["mean"]
            msg += (f", held-out mAP@0.5 {r['mAP@0.5']['mean']:.4f} "
                    + " ".join(f"{c} {r['mAP@0.5'][c]:.3f}" for c in CLASSES[1:] if c in r["mAP@0.5"])
                    + f", mAP@0.7 {r['mAP@0.7']['mean']:.4f}")
            if score > best[0]:
                best = (score, {k: v.clone() for k, v in net.state_dict().items()}, epoch + 1)
        print(msg, flush=True)
    net.load_state_dict(best[1])
    net = net.to(memory_format=torch.contiguous_format).eval()
    train_s = time.time() - t0

    report = {
        "held_out_collection_subjects": evaluate(net, x[vi], vtargets, anchors, src_w, src_h),
        "evaluation_subjects": evaluate(net, ex, etargets, anchors, src_w, src_h),
    }
    for name, folder in extra:
        xx, xt, _, _ = load_set(folder, W, H)
        report[name] = evaluate(net, xx, xt, anchors, src_w, src_h)
        del xx
    e = report["evaluation_subjects"]
    print("evaluation: mAP@0.5 " + json.dumps(e["mAP@0.5"]) + ", mAP@0.7 " + json.dumps(e["mAP@0.7"]))
    for name, r in report.items():
        print(summary(name, r))

    # ---- export
    out = a.out
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    exported = Exported(net).eval()
    torch.onnx.export(exported, (torch.zeros(1, 3, H, W),), out, input_names=["image"],
                      output_names=["boxes", "scores"], opset_version=OPSET, dynamo=False)
    sha = hashlib.sha256(open(out, "rb").read()).hexdigest()

    import onnx
    import onnxruntime as ort

    ops = sorted({n.op_type for n in onnx.load(out).graph.node})
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(out, so, providers=["CPUExecutionProvider"])
    A, C = len(anchors), len(CLASSES)
    assert [o.shape for o in sess.get_outputs()] == [[1, A, 4], [1, A, C]], sess.get_outputs()

    # speed: ONNX Runtime, one thread, batch 1
    inp = normalise_u8(ex[:1])
    for _ in range(20):
        sess.run(None, {"image": inp})
    ts = []
    for k in range(200):
        t = time.perf_counter()
        sess.run(None, {"image": normalise_u8(ex[k % len(ex) : k % len(ex) + 1])})
        ts.append(time.perf_counter() - t)
    ts = np.array(ts) * 1e3
    # (normalisation is inside the timed call above; time the model alone too)
    tm = []
    for _ in range(200):
        t = time.perf_counter()
        sess.run(None, {"image": inp})
        tm.append(time.perf_counter() - t)
    tm = np.array(tm) * 1e3
    speed = {"onnxruntime_single_thread_ms_median": float(np.median(tm)),
             "onnxruntime_single_thread_ms_p90": float(np.percentile(tm, 90)),
             "onnxruntime_single_thread_ms_median_with_normalisation": float(np.median(ts)),
             "frames_per_s": float(1e3 / np.median(tm)),
             "onnxruntime": ort.__version__, "machine": platform.machine(), "cpu_count": os.cpu_count(),
             "note": "intra_op_num_threads=1, batch 1, median of 200 runs after 20 warm-up runs, on a 2-core "
                     "machine shared with other jobs; tract on one core is measured on the Rust side",
             "multiply_adds": int(macs), "parameters": int(params)}
    print(f"speed: ORT one thread {speed['onnxruntime_single_thread_ms_median']:.2f} ms median")
    blank = blank_frames(sess, anchors, W, H)
    print(f"blank frames, highest score per class: {json.dumps(blank)}")

    # ---- golden fixture: three evaluation images with thumb, fingers and object in view
    rng = np.random.default_rng(a.seed)
    full = [i for i, (b, l, d) in enumerate(etargets) if {1, 2, 3} <= set(l.tolist())]
    pick = [int(i) for i in rng.choice(full if len(full) >= 3 else np.arange(len(ex)), 3, replace=False)]
    cases = []
    max_diff = 0.0
    for n, i in enumerate(pick):
        xin = normalise_u8(ex[i : i + 1])
        b_ort, s_ort = sess.run(None, {"image": xin})
        with torch.no_grad():
            b_t, s_t = exported(torch.from_numpy(xin))
        max_diff = max(max_diff, float(np.abs(b_ort - b_t.numpy()).max()), float(np.abs(s_ort - s_t.numpy()).max()))
        dets = detect(b_ort[0], s_ort[0], anchors, GOLDEN_SCORE, src_w, src_h)
        case = {"name": enames[i]}
        if n == 0:  # the first case stores the exact model input, the others the RGB it is derived from
            case["input_b64"] = base64.b64encode(xin.astype("<f4").tobytes()).decode()
        else:
            case["image_rgb_b64"] = base64.b64encode(ex[i].tobytes()).decode()
        case["boxes_b64"] = base64.b64encode(b_ort.astype("<f4").tobytes()).decode()
        case["scores_b64"] = base64.b64encode(s_ort.astype("<f4").tobytes()).decode()
        case["detections"] = [{"class": CLASSES[c], "score": s, "box_px": bx} for c, s, bx in dets]
        case["ground_truth"] = [{"class": CLASSES[int(c)], "box_px": (bx * np.array([src_w, src_h] * 2)).tolist()}
                                for bx, c in zip(etargets[i][0], etargets[i][1])]
        cases.append(case)
    if max_diff > 1e-4:
        sys.exit(f"ONNX Runtime and torch disagree by {max_diff}")
    os.makedirs(os.path.dirname(os.path.abspath(a.golden)), exist_ok=True)
    with open(a.golden, "w") as f:
        json.dump({"model": os.path.basename(out), "sha256": sha, "tolerance": 1e-4, "onnxruntime": ort.__version__,
                   "input_from_rgb": "image_rgb_b64 is H x W x 3 uint8 (row-major, RGB) at the model's input size "
                                     "(= the camera's, no resize); input[0, c, y, x] = (float32(u8) / 255 - mean[c]) "
                                     "/ std[c] in float32 with the card's mean and std (0.5, 0.25: exact)",
                   "decoding": {"score_threshold": GOLDEN_SCORE, "nms_iou": NMS_IOU, "top_k_per_class": TOP_K,
                                "per_class": True, "softmax": True, "clip": False},
                   "cases": cases}, f)
        f.write("\n")

    name = os.path.splitext(os.path.basename(out))[0]
    card = {
        "name": name,
        "kind": "ssd",
        "description": "SSD fingertip and object detector: depthwise-separable backbone (24..128 channels, 4x4 stride-4 stem) at the "
                       "camera's 320x180, a light top-down path (1x1 laterals, nearest 2x upsampling) and SSDLite heads on "
                       "feature maps of stride 4, 8, 16 and 32; raw outputs, "
                       "decoding and NMS in the controller.",
        "sha256": sha,
        "input": {"name": "image", "shape": [1, 3, H, W], "layout": "NCHW", "color": "rgb",
                  "mean": MEAN, "std": STD},
        "source_image": {"width": src_w, "height": src_h},
        "outputs": {"boxes": {"name": "boxes", "shape": [1, A, 4]},
                    "scores": {"name": "scores", "shape": [1, A, C], "kind": "logits"}},
        "classes": CLASSES,
        "anchors": [[round(float(v), 7) for v in r] for r in anchors],
        "variances": VARIANCES,
        "decode": "center_size",
        "anchor_layout": {
            "order": "feature map (stride 4, 8, 16, 32), row, column, anchor",
            "feature_maps": [{"stride": s, "rows": fh, "cols": fw, "sizes_px_w_h_or_w_h_dx_dy": [list(z) for z in sz]}
                             for s, (fh, fw), sz in zip(STRIDES, fsizes, ANCHOR_SIZES)],
            "centre": "((col + 0.5) / cols + dx / W, (row + 0.5) / rows + dy / H), dx = dy = 0 unless listed",
            "coverage_train_boxes": cov,
        },
        "postprocess": {"softmax": True, "score_threshold": GOLDEN_SCORE, "nms_iou": NMS_IOU, "per_class": True,
                        "top_k_per_class": TOP_K},
        "data": {"train": ",".join(os.path.relpath(t) for t in a.train.split(",")), "evaluation": os.path.relpath(a.eval),
                 **({"extra_evaluation": {n: os.path.relpath(f) for n, f in extra}} if extra else {}),
                 "command": a.command,
                 "format": "Pascal VOC XML beside each image (labelImg)",
                 "train_images": int(len(ti)), "held_out_images": int(len(vi)),
                 "held_out_subjects": sorted(val_subjects), "evaluation_images": int(len(ex))},
        "command": shlex.join([os.path.relpath(sys.argv[0])] + sys.argv[1:]),
        "training": {**({"init": {"file": os.path.relpath(a.init), "sha256": init_sha,
                                  "note": "fine-tuned from this model's weights, BatchNorm statistics frozen"}}
                        if init_sha else {}),
                     "epochs": a.epochs, "best_epoch": best[2], "batch": a.batch, "lr": a.lr, "optimiser": "AdamW, one-cycle",
                     "seed": a.seed, "flip_p": a.flip, "loss": "MultiBox: smooth-L1 + cross-entropy, 3:1 hard negatives, "
                     f"IoU >= {a.match_iou} matching plus each box's best anchor",
                     "augmentation": "per-channel gain 0.85..1.15, saturation 0.6..1.4, contrast 0.65..1.35, "
                                     "brightness +-0.15, Gaussian noise sigma 0..0.04; scale 0.8..1.45 (+-8% aspect), "
                                     "random translation, horizontal flip; boxes less than 45% visible dropped",
                     "seconds": round(train_s, 1), "torch": torch.__version__, "onnx_opset": OPSET,
                     "onnx_ops": ops, "parameters": int(params), "multiply_adds": int(macs),
                     "machine": platform.machine()},
        "metrics": report,
        "blank_frames": {"highest_score_per_class": blank,
                         "note": "uniform 320x180 frames (u8 0, 128, 255): nothing in view"},
        "speed": speed,
        "golden": {"file": os.path.relpath(a.golden), "onnxruntime_vs_torch_max_abs_diff": max_diff},
    }
    with open(os.path.splitext(out)[0] + ".json", "w") as f:
        json.dump(card, f, indent=1, ensure_ascii=False)
        f.write("\n")
    write_markdown(os.path.splitext(out)[0] + ".md", card)
    print(f"{out}: sha256 {sha}, evaluation mAP@0.5 {e['mAP@0.5']['mean']:.4f}, mAP@0.7 {e['mAP@0.7']['mean']:.4f}; "
          f"trained in {train_s:.0f} s")


def write_markdown(path, card):
    m = card["metrics"]
    t = card["training"]
    lay = card["anchor_layout"]
    lines = [
        f"# Model card: {card['name']}",
        "",
        card["description"],
        "",
        f"- File: `{card['name']}.onnx`, sha256 `{card['sha256']}` (checked by the controller at start-up).",
        f"- Input `image` {card['input']['shape']} NCHW, RGB, value = (u8 / 255 - {card['input']['mean']}) / "
        f"{card['input']['std']}; the camera's {card['source_image']['width']}x{card['source_image']['height']} "
        "image is fed as it is (model input = camera size, no resize).",
        f"- Outputs `boxes` {card['outputs']['boxes']['shape']} (raw center-size deltas, variances "
        f"{card['variances']}) and `scores` {card['outputs']['scores']['shape']} (raw logits; softmax in the "
        "controller), classes " + ", ".join(card["classes"]) + " (0 = background).",
        f"- Network: {t['parameters']} parameters, {t['multiply_adds'] / 1e6:.1f} M multiply-adds per frame; "
        f"ONNX ops {', '.join(t['onnx_ops'])}. ONNX Runtime, one thread: "
        f"{card['speed']['onnxruntime_single_thread_ms_median']:.2f} ms per frame (median).",
        f"- Anchors ({len(card['anchors'])}, listed in `{card['name']}.json`, order {lay['order']}):",
    ]
    for fm in lay["feature_maps"]:
        lines.append(f"  - stride {fm['stride']}, {fm['rows']}x{fm['cols']} cells, (w, h) px "
                     + ", ".join(f"{z[0]}x{z[1]}" + (f" at ({z[2]:+d}, {z[3]:+d}) px" if len(z) > 2 else "")
                               for z in fm["sizes_px_w_h_or_w_h_dx_dy"]))
    d = card["data"]
    lines += [
        f"- Data: `{d['command']}`; {d['train_images']} training images (`{d['train']}`), {d['held_out_images']} "
        f"of held-out subjects {', '.join(d['held_out_subjects']) or '(by file name)'} (model selection), "
        f"{d['evaluation_images']} of the 30 evaluation subjects (`{d['evaluation']}`, never trained on; the "
        "\"evaluation subjects\" rows below). Pascal VOC XML as labelImg "
        "writes it: a lab's labelImg folder trains the same way.",
        f"- Training: `{card['command']}`; {t['epochs']} epochs (best {t['best_epoch']}), {t['optimiser']} lr "
        f"{t['lr']}, batch {t['batch']}, seed {t['seed']}; {t['loss']}; augmentation: {t['augmentation']}; "
        f"{t['seconds']} s on this machine (2 shared cores), torch {t['torch']}.",
    ]
    if "init" in t:
        lines.append(f"- Fine-tuned from `{t['init']['file']}` (sha256 `{t['init']['sha256']}`, made by the step "
                     "before it in `training/make_models.sh`), its BatchNorm statistics frozen.")
    lines += [
        "- Regenerate: `training/make_models.sh` (data, then the torque CNN, then this model).",
        "",
        "## Metrics (VOC all-point AP; detections: softmax, score >= 0.01, per-class NMS IoU 0.45, top 200)",
        "",
        "| set | images | mAP@0.5 | " + " | ".join(f"{c} @0.5" for c in card["classes"][1:]) + " | mAP@0.7 | "
        + " | ".join(f"{c} @0.7" for c in card["classes"][1:]) + " |",
        "|---|---|---|" + "---|" * 3 + "---|" + "---|" * 3,
    ]
    for k, v in m.items():
        ap = lambda m, c: f"{m[c]:.4f}" if c in m else "no box"
        lines.append(f"| {k.replace('_', ' ')} | {v['images']} | {v['mAP@0.5']['mean']:.4f} | "
                     + " | ".join(ap(v["mAP@0.5"], c) for c in card["classes"][1:])
                     + f" | {v['mAP@0.7']['mean']:.4f} | "
                     + " | ".join(ap(v["mAP@0.7"], c) for c in card["classes"][1:]) + " |")
    op = m["evaluation_subjects"]["at_score_0.5_iou_0.5"]
    lines += ["", "At the controller's operating point (score >= 0.5, IoU 0.5), evaluation subjects:", "",
              "| class | boxes | recall | precision |", "|---|---|---|---|"]
    for c, v in op.items():
        lines.append(f"| {c} | {v['boxes']} | {v['recall']:.4f} | {v['precision']:.4f} |")
    e = m["evaluation_subjects"]
    if "difficult_boxes" in e:
        hard = e["difficult_boxes"]
        every = e["mAP@0.5_difficult_counted"]
        lines += ["", "Difficult boxes (VOC's rule, as `handover sim images` marks them: a fingertip with less than 30% "
                  "of its unoccluded silhouette visible, written `<difficult>1</difficult>`) neither count nor "
                  "penalise, in training (their anchors are ignored) and in scoring: on the evaluation subjects "
                  + ", ".join(f"{n} {c}" for c, n in hard.items() if n) + " boxes. Counted as any other box: mAP@0.5 "
                  f"{every['mean']:.4f} (" + ", ".join(f"{c} {every[c]:.4f}" for c in card["classes"][1:]) + ")."]
    for k, folder in card["data"].get("extra_evaluation", {}).items():
        v = m[k]
        lines += ["", f"Further evaluation set {k} (`{folder}`): difficult boxes "
                  + (", ".join(f"{n} {c}" for c, n in v["difficult_boxes"].items() if n) or "none")
                  + "; counted as any other box: "
                  f"mAP@0.5 {v['mAP@0.5_difficult_counted']['mean']:.4f} ("
                  + ", ".join(f"{c} {v['mAP@0.5_difficult_counted'][c]:.4f}" for c in card["classes"][1:]
                              if c in v["mAP@0.5_difficult_counted"]) + ")."]
    free = [(k, v["object_free"]) for k, v in m.items() if "object_free" in v]
    if free:
        lines += ["", "Frames with no object in them (`sim images --without-object`: the same hands and looks, nothing "
                  "in the gripper), an object box at score >= 0.5: "
                  + "; ".join(f"{k.replace('_', ' ')} {f['object_box_at_0.5']} of {f['images']} (highest score "
                              f"{f['max_object_score']:.3f})" for k, f in free) + "."]
    if "blank_frames" in card:
        lines += ["", "Uniform frames (nothing in view), highest score per class: "
                  + "; ".join(f"{n} " + ", ".join(f"{c} {p:.3f}" for c, p in v.items())
                              for n, v in card["blank_frames"]["highest_score_per_class"].items()) + "."]
    lines += ["", "tract's time for this file on one core, beside ONNX Runtime's in the same run: "
              "`interop/engine_ratio.py` (BENCHMARKS.md has the figures)."]
    lines += ["", f"Golden fixture: `{card['golden']['file']}` (ONNX Runtime outputs of three evaluation images; "
              f"ONNX Runtime vs torch max |diff| {card['golden']['onnxruntime_vs_torch_max_abs_diff']:.1e}).", "",
              "Limits: trained on the simulator's renders (one eye-in-hand camera pose family, three object kinds, "
              "synthetic hands: the renderer's capsule hand and its skinned WebXR mesh"
              + ("; the ray caster's and, fine-tuned, Blender Cycles' frames of the same scene descriptions"
                 if "init" in t else "") + "); a real camera needs "
              "labelled images of its own (labelImg), trained the same way. "
              "Most missed fingertips are small: under 8 px on a side (far fingers seen side-on, about 10x6 px).", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    main()
