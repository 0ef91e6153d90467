#!/usr/bin/env python3
"""Train UDepth from scratch, or fine-tune an authors' checkpoint, on RGB-D pairs.

    python tools/train_udepth.py --images RGB_DIR --gt DEPTH_DIR --out RUN_DIR \
        [--unlabeled IMAGES_DIR] [--init model_RMI.pth] [--variant rmi] [--size 320x240]
    python tools/train_udepth.py --self-check

Data: images pair with ground truth by file-name stem as in aquadepth's dataset mode
(``0003.tiff`` ↔ ``0003_depth.tif``; float TIFF / EXR / npy in metres, integer PNG with
--gt-scale; non-finite or ≤ 0 = invalid, masked). --unlabeled folders feed the domain loss only.

Targets: the network emits a relative map in [0.001, 1], larger = nearer (UDepth's
convention). Metric ground truth d (metres) becomes ``clip(near / d, 0.001, 1)``, ``near``
= --near-m (default: the 1st percentile of the training pairs' valid depths). The data loss
is scale invariant, so ``near`` only weighs the χ² and domain terms.

Loss (tools/udepth/losses.py, the paper's §"Hàm mất mát mục tiêu"):
``δ_χ²·L_χ² + δ_data·L_data + δ_domain·L_domain`` with δ = 0.3 / 0.6 / 0.1, α = 10, λ = 0.85;
the domain projection's τ are fitted by least squares on the training targets (--tau fit,
the paper's rule) or the authors' USOD10K constants (--tau authors). Predictions (H/2 × W/2)
are upsampled bilinearly to the target's size before the labeled terms, as the authors' loss
module does.

Training: AdamW, linear warm-up then cosine decay, gradient norm clipped to --clip-grad, encoder at --encoder-lr-mult × --lr
(default 0.1 when fine-tuning, 1 from scratch); optionally --logit-penalty × the mean variance of
the 80 bin logits per pixel (not in the paper; 0 by default; logged as ``logit_std`` either
way); optionally --stability W: W × the mean squared change of the map when ±--stability-noise/255
uniform noise is added to the input (a second forward pass per step; not in the paper; off by
default); augmentation (random crop 60–100 % of the
area, horizontal flip, per-channel gain and gamma, sensor noise) unless --no-augment;
deterministic for a given --seed on one device and thread count (--time-budget, if it stops a
run early, makes the stop point depend on speed). Each epoch ends with the validation split's
dataset-mode metrics (inverse-space scale-shift alignment, as ``aquadepth evaluate``).
Checkpoints ``RUN_DIR/last.pth`` and ``best.pth`` (lowest validation abs_rel; the training loss
without a validation split) are bare state dicts with the authors' parameter names: they load
in tools/export_udepth.py --checkpoint and in the authors' code. ``RUN_DIR/train.json`` logs
the arguments, τ, near and every epoch. CUDA is used when present (--device).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def parse_size(text: str) -> tuple[int, int]:
    from export_udepth import parse_size as checked

    return checked(text)


def to_space(rgb, space: str):
    """[N, 3, H, W] RGB → the network input (RMI: R, max(G, B), luma; SPEC §2)."""
    import torch

    if space == "rgb":
        return rgb
    r, g, b = rgb[:, 0:1], rgb[:, 1:2], rgb[:, 2:3]
    return torch.cat([r, torch.maximum(g, b), 0.299 * r + 0.587 * g + 0.114 * b], dim=1)


def masked_resize(depth, size):
    """[N, 1, H, W] metres with 0 = invalid → area average of the valid pixels at ``size``."""
    import torch.nn.functional as F

    m = (depth > 0).float()
    num = F.interpolate(depth * m, size=size, mode="area")
    den = F.interpolate(m, size=size, mode="area")
    return num / den.clamp_min(1e-6), den > 0.5


class Sampler:
    """Crops, flips and photometric changes; every draw comes from one seeded generator."""

    def __init__(self, seed: int, size: tuple[int, int], augment: bool):
        import torch

        self.g = torch.Generator().manual_seed(seed)
        self.w, self.h = size
        self.augment = augment

    def _u(self, lo: float, hi: float, n: int = 1):
        import torch

        return lo + (hi - lo) * torch.rand(n, generator=self.g)

    def sample(self, rgb, depth=None):
        """rgb [3, H0, W0] (and depth [1, H0, W0]) → rgb [3, h, w] (and depth [1, h, w], mask)."""
        import torch
        import torch.nn.functional as F

        h0, w0 = rgb.shape[1:]
        if self.augment:
            area = float(self._u(0.6, 1.0))
            aspect = self.w / self.h
            ch = min(h0, round(math.sqrt(area * h0 * w0 / aspect)))
            cw = min(w0, round(ch * aspect))
            y = int(torch.randint(0, h0 - ch + 1, (1,), generator=self.g))
            x = int(torch.randint(0, w0 - cw + 1, (1,), generator=self.g))
            rgb = rgb[:, y : y + ch, x : x + cw]
            depth = None if depth is None else depth[:, y : y + ch, x : x + cw]
            if float(self._u(0, 1)) < 0.5:
                rgb = rgb.flip(-1)
                depth = None if depth is None else depth.flip(-1)
        rgb = F.interpolate(rgb[None], size=(self.h, self.w), mode="bilinear", antialias=True, align_corners=False)[0]
        if self.augment:
            gain = self._u(0.85, 1.15, 3).reshape(3, 1, 1) * self._u(0.8, 1.2)
            gamma = float(self._u(0.8, 1.25))
            sigma = float(self._u(0.0, 0.01))
            rgb = (rgb.clamp(0, 1) ** gamma) * gain
            rgb = rgb + sigma * torch.randn(rgb.shape, generator=self.g)
        rgb = rgb.clamp(0, 1)
        if depth is None:
            return rgb, None, None
        d, m = masked_resize(depth[None], (self.h, self.w))
        return rgb, d[0], m[0]


def load_pairs(args):
    import torch

    from udepth.data import pair_folders, read_depth, read_rgb

    if len(args.images) != len(args.gt):
        raise SystemExit("--images and --gt must be given the same number of times")
    items = []
    for idir, gdir in zip(args.images, args.gt):
        pairs, skipped = pair_folders(idir, gdir)
        for name, why in skipped:
            print(f"skipped {name}: {why}")
        for stem, ip, gp in pairs:
            rgb = read_rgb(ip)
            d = read_depth(gp, args.gt_scale)
            if d.shape != rgb.shape[:2]:
                # ground truth of another size: resample the image to it (the depth is the label)
                rgb = torch.nn.functional.interpolate(
                    torch.from_numpy(rgb).permute(2, 0, 1)[None], size=d.shape, mode="bilinear", antialias=True
                )[0].permute(1, 2, 0).numpy()
            if not (d > 0).any():
                print(f"skipped {stem}: no valid depth")
                continue
            items.append(
                {
                    "stem": stem,
                    "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
                    "depth": torch.from_numpy(d)[None],
                }
            )
    return items


def split(items, val_fraction: float, val_stems: str | None, seed: int):
    if val_stems:
        want = set(val_stems.split(","))
        return [i for i in items if i["stem"] not in want], [i for i in items if i["stem"] in want]
    k = int(round(val_fraction * len(items)))
    if k == 0:
        return items, []
    order = np.random.default_rng(seed).permutation(len(items))
    val = set(order[:k].tolist())
    return [it for j, it in enumerate(items) if j not in val], [it for j, it in enumerate(items) if j in val]


def validate(model, items, args, device, tau, near) -> dict:
    """Mean dataset-mode metrics and loss over the validation frames (no augmentation)."""
    import torch
    import torch.nn.functional as F

    from udepth import losses
    from udepth.data import metrics

    w, h = args.size
    model.eval()
    rows, losses_, spreads = [], [], []
    with torch.no_grad():
        for it in items:
            rgb = F.interpolate(it["rgb"][None], size=(h, w), mode="bilinear", antialias=True).to(device)
            pred = model(to_space(rgb, args.variant))[1]
            d, m = masked_resize(it["depth"][None].to(device), (h, w))
            target = (near / d.clamp_min(1e-6)).clamp(0.001, 1.0)
            up = F.interpolate(pred, size=(h, w), mode="bilinear", align_corners=True)
            total, _ = losses.combined(up, target, m, rgb, tau, args.deltas, args.alpha, args.lam)
            losses_.append(float(total))
            spreads.append(float(pred.std()))
            full = F.interpolate(pred, size=it["depth"].shape[1:], mode="bilinear", align_corners=False)
            r = metrics(full[0, 0].cpu().numpy(), it["depth"][0].numpy(), max_depth=args.max_depth)
            if r is not None:
                rows.append(r)
    model.train()
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} if rows else {}
    out["loss"] = float(np.mean(losses_)) if losses_ else float("nan")
    # a collapsed network (every pixel the same bin mixture) shows as a spread near 0
    out["pred_std"] = float(np.mean(spreads)) if spreads else float("nan")
    return out


def self_check() -> int:
    """Closed-form checks of the losses, τ fit, metrics, pairing and checkpoint format."""
    import tempfile

    import torch

    from udepth import UDepth, load_checkpoint, losses
    from udepth.data import metrics, pair_folders

    fails = []

    def check(name, got, want, tol):
        ok = abs(got - want) <= tol
        print(f"  {'ok ' if ok else 'FAIL'} {name}: {got:.9g} (expected {want:.9g})")
        if not ok:
            fails.append(name)

    torch.manual_seed(0)
    shape = (2, 1, 6, 8)
    mask = torch.ones(shape, dtype=torch.bool)
    mask[0, 0, :2] = False
    check("chi2 of a constant 0.2 offset", float(losses.chi2_loss(torch.full(shape, 0.5), torch.full(shape, 0.7), mask)), 0.04, 1e-7)
    tgt = torch.rand(shape) * 0.9 + 0.05
    c = 1.7
    # t = log c everywhere: α·sqrt(t² − λt²) = α·|log c|·sqrt(1 − λ)
    check("data loss, pred = c·target", float(losses.data_loss(c * tgt, tgt, mask, eps=0)), 10 * math.log(c) * math.sqrt(0.15), 1e-5)
    # (float64: in float32 the cancellation inside the root leaves ~1e-8, i.e. 1e-3 after α·sqrt)
    check("data loss, λ = 1 is scale invariant", float(losses.data_loss(c * tgt.double(), tgt.double(), mask, lam=1.0, eps=0)), 0.0, 1e-6)
    # two pixels, t = (log 2, 0): mean t² = (ln2)²/2, (Σt)²/N² = (ln2)²/4
    p2, t2, m2 = torch.tensor([2.0, 1.0]), torch.tensor([1.0, 1.0]), torch.tensor([True, True])
    want = 10 * math.sqrt(math.log(2) ** 2 / 2 - 0.85 * math.log(2) ** 2 / 4)
    check("data loss, t = (ln 2, 0)", float(losses.data_loss(p2, t2, m2, eps=0)), want, 1e-5)
    rgb = torch.rand(2, 3, 12, 16)
    tau = (0.41, 0.52, -0.33)
    prior = losses.domain_prior(rgb, tau, (12, 16))
    r, mm = rgb[:, 0:1], torch.maximum(rgb[:, 1:2], rgb[:, 2:3])
    want = min(1.0, max(0.001, 0.41 + 0.52 * float(r[1, 0, 3, 5]) - 0.33 * float(mm[1, 0, 3, 5])))
    check("domain prior at one pixel", float(prior[1, 0, 3, 5]), want, 1e-6)
    check("domain prior clipped to [0.001, 1]", float(losses.domain_prior(rgb, (2.0, 0, 0), (12, 16)).max()), 1.0, 0)
    check("domain loss, pred = prior + 0.1", float(losses.domain_loss(prior + 0.1, rgb, tau)), 0.01, 1e-7)
    fit = losses.fit_tau([rgb[i] for i in range(2)], [prior[i, 0] for i in range(2)], [torch.ones(12, 16, dtype=torch.bool)] * 2)
    for k in range(3):
        check(f"fit_tau recovers τ{k}", fit[k], tau[k], 1e-6)
    deltas = {"chi2": 0.3, "data": 0.6, "domain": 0.1}
    pred = torch.rand(2, 1, 12, 16) * 0.8 + 0.1
    target = torch.rand(2, 1, 12, 16) * 0.8 + 0.1
    m = torch.ones_like(pred, dtype=torch.bool)
    total, terms = losses.combined(pred, target, m, rgb, tau, deltas)
    check("combined = Σ δ·L", float(total), 0.3 * terms["chi2"] + 0.6 * terms["data"] + 0.1 * terms["domain"], 1e-6)
    total_u, terms_u = losses.combined(pred, None, None, rgb, tau, deltas)
    check("unlabeled batch: domain term only", float(total_u), 0.1 * terms_u["domain"], 1e-7)
    pd = (torch.rand(3, 1, 4, 5, dtype=torch.float64) + 0.1).requires_grad_()
    td = torch.rand(3, 1, 4, 5, dtype=torch.float64) + 0.1
    ok = torch.autograd.gradcheck(lambda p: losses.data_loss(p, td, torch.ones_like(td, dtype=torch.bool)), (pd,))
    check("data loss gradient (gradcheck)", float(ok), 1.0, 0)
    gt = np.random.default_rng(0).uniform(0.5, 10, (20, 30))
    res = metrics(0.3 / gt + 0.02, gt)  # exact up to an inverse-space scale and shift
    check("metrics: affine inverse prediction, abs_rel", res["abs_rel"], 0.0, 1e-9)
    check("metrics: delta1", res["delta1"], 1.0, 0)
    with tempfile.TemporaryDirectory() as tmp:
        a, b = os.path.join(tmp, "rgb"), os.path.join(tmp, "depth")
        os.makedirs(a)
        os.makedirs(b)
        for n in ("0001.tiff", "0002.png", "0003.jpg", "notes.txt"):
            open(os.path.join(a, n), "w").close()
        for n in ("0001_depth.tif", "0002.npy", "0002_depth.exr"):
            open(os.path.join(b, n), "w").close()
        pairs, skipped = pair_folders(a, b)
        check("pairing: 0001.tiff ↔ 0001_depth.tif", float([p[0] for p in pairs] == ["0001"]), 1.0, 0)
        check("pairing: ambiguous and unmatched reported", float(sorted(s[0] for s in skipped) == ["0002.png", "0003.jpg"]), 1.0, 0)
        net = UDepth()
        path = os.path.join(tmp, "ck.pth")
        torch.save(net.state_dict(), path)
        load_checkpoint(UDepth(), path)  # strict: raises on any name/shape mismatch
        check("checkpoint: authors' names, strict load", 1.0, 1.0, 0)
    print("self-check: " + ("all passed" if not fails else f"{len(fails)} FAILED: {', '.join(fails)}"))
    return 1 if fails else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--self-check", action="store_true", help="run the closed-form checks and exit")
    ap.add_argument("--images", action="append", default=[], help="folder of RGB images (repeatable, pairs with --gt)")
    ap.add_argument("--gt", action="append", default=[], help="folder of ground truth (may equal --images)")
    ap.add_argument("--gt-scale", type=float, help="metres per count, for integer PNG ground truth")
    ap.add_argument("--unlabeled", action="append", default=[], help="folder of images for the domain loss only")
    ap.add_argument("--unlabeled-per-step", type=int, default=1, help="unlabeled images added to each batch")
    ap.add_argument("--out", help="run folder (checkpoints, train.json)")
    ap.add_argument("--init", help="fine-tune from this checkpoint (the authors' format); default: from scratch")
    ap.add_argument("--variant", choices=("rmi", "rgb"), default="rmi", help="input space")
    ap.add_argument("--size", type=parse_size, default=(320, 240), metavar="WxH", help="training input size (default 320x240)")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--encoder-lr-mult", type=float, help="encoder lr factor (default 0.1 with --init, else 1)")
    ap.add_argument("--weight-decay", type=float, default=0.01)
    ap.add_argument("--warmup", type=float, default=0.05, help="warm-up fraction of the steps")
    ap.add_argument("--clip-grad", type=float, default=1.0, help="max gradient norm (0 = off)")
    ap.add_argument(
        "--logit-penalty",
        type=float,
        default=0.0,
        help="weight of the bin-logit spread penalty (mean variance of the 80 logits per pixel); 0 = the paper's objective",
    )
    ap.add_argument("--delta-chi2", type=float, default=losses_default("chi2"))
    ap.add_argument("--delta-data", type=float, default=losses_default("data"))
    ap.add_argument("--delta-domain", type=float, default=losses_default("domain"))
    ap.add_argument("--alpha", type=float, default=10.0, help="data-loss scale α (paper: 10)")
    ap.add_argument("--lam", type=float, default=0.85, help="data-loss balance λ (paper: 0.85)")
    ap.add_argument("--tau", default="fit", help="domain projection τ: fit (least squares on the training targets), authors, or T0,T1,T2")
    ap.add_argument("--near-m", type=float, help="target = near/depth (default: 1st percentile of valid training depths)")
    ap.add_argument(
        "--stability",
        type=float,
        default=0.0,
        help="weight of the stability term: mean squared change of the map under ±--stability-noise/255 input noise (0 = off)",
    )
    ap.add_argument("--stability-noise", type=float, default=1.0, metavar="LEVELS", help="input noise of the stability term, in 8-bit levels")
    ap.add_argument("--val-fraction", type=float, default=0.2)
    ap.add_argument("--val-stems", help="comma list of stems for validation (instead of --val-fraction)")
    ap.add_argument("--max-depth", type=float, default=np.inf, help="validation metrics' max_depth")
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda")
    ap.add_argument("--threads", type=int, help="CPU threads (torch.set_num_threads)")
    ap.add_argument("--time-budget", type=float, metavar="MIN", help="stop after this many minutes (then validate, save)")
    args = ap.parse_args(argv)
    if args.self_check:
        return self_check()
    if not args.images or not args.out:
        ap.error("--images, --gt and --out are required (or --self-check)")

    import torch

    from udepth import UDepth, load_checkpoint, losses

    t_start = time.time()
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else ("cpu" if args.device == "auto" else args.device))
    args.deltas = {"chi2": args.delta_chi2, "data": args.delta_data, "domain": args.delta_domain}

    items = load_pairs(args)
    if not items:
        raise SystemExit("no usable RGB-D pairs")
    train, val = split(items, args.val_fraction, args.val_stems, args.seed)
    unl = []
    from udepth.data import image_list, read_rgb

    for folder in args.unlabeled:
        unl += [torch.from_numpy(np.ascontiguousarray(read_rgb(p).transpose(2, 0, 1))) for p in image_list(folder)]
    print(f"{len(train)} training pairs, {len(val)} validation ({', '.join(i['stem'] for i in val) or 'none'}), {len(unl)} unlabeled images")

    valid = torch.cat([it["depth"][it["depth"] > 0] for it in train])
    near = args.near_m or float(torch.quantile(valid[:: max(1, valid.numel() // 1_000_000)], 0.01))
    w, h = args.size
    if args.tau == "fit":
        rgbs, tg, ms = [], [], []
        for it in train:
            rgb = torch.nn.functional.interpolate(it["rgb"][None], size=(h, w), mode="bilinear", antialias=True)[0]
            d, m = masked_resize(it["depth"][None], (h, w))
            rgbs.append(rgb)
            tg.append((near / d[0, 0].clamp_min(1e-6)).clamp(0.001, 1))
            ms.append(m[0, 0])
        tau = losses.fit_tau(rgbs, tg, ms)
    elif args.tau == "authors":
        tau = losses.AUTHORS_TAU
    else:
        tau = tuple(float(v) for v in args.tau.split(","))
        if len(tau) != 3:
            ap.error("--tau T0,T1,T2 needs three numbers")
    print(f"target = clip({near:.4f} m / depth, 0.001, 1); domain projection τ = {tuple(round(t, 6) for t in tau)}")

    model = UDepth(head="reference")
    if args.init:
        load_checkpoint(model, args.init)
    model.to(device).train()
    enc_mult = args.encoder_lr_mult if args.encoder_lr_mult is not None else (0.1 if args.init else 1.0)
    enc = list(model.encoder.parameters())
    enc_ids = {id(p) for p in enc}
    rest = [p for p in model.parameters() if id(p) not in enc_ids]
    opt = torch.optim.AdamW(
        [{"params": enc, "lr": args.lr * enc_mult}, {"params": rest, "lr": args.lr}], weight_decay=args.weight_decay
    )
    base_lrs = [g["lr"] for g in opt.param_groups]
    steps_per_epoch = max(1, math.ceil(len(train) / args.batch_size))
    total_steps = steps_per_epoch * args.epochs
    warm = max(1, int(args.warmup * total_steps))

    def lr_factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        return 0.5 * (1 + math.cos(math.pi * (step - warm) / max(1, total_steps - warm)))

    # The bin logits of the last forward pass, for the spread penalty and the log: without a
    # bound the decoder's activations can grow until the softmax is one-hot everywhere (a
    # constant map whose gradients vanish), which --logit-penalty prevents.
    seen: dict[str, torch.Tensor] = {}
    model.conv_out[0].register_forward_hook(lambda _m, _i, out: seen.__setitem__("logits", out))
    sampler = Sampler(args.seed, args.size, not args.no_augment)
    order_rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    log = {
        "args": {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in vars(args).items()},
        "near_m": near,
        "tau": tau,
        "train_stems": [i["stem"] for i in train],
        "val_stems": [i["stem"] for i in val],
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
        "epochs": [],
    }
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None

    best = math.inf
    step = 0
    stopped = False
    for epoch in range(args.epochs):
        perm = order_rng.permutation(len(train))
        batches = [perm[i : i + args.batch_size] for i in range(0, len(perm), args.batch_size)]
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{args.epochs}", file=sys.stderr, leave=False) if tqdm else batches
        sums: dict[str, float] = {}
        done = 0
        for idx in bar:
            for g, lr0 in zip(opt.param_groups, base_lrs):
                g["lr"] = lr0 * lr_factor(step)
            samples = [sampler.sample(train[j]["rgb"], train[j]["depth"]) for j in idx]
            rgb = torch.stack([s[0] for s in samples])
            d = torch.stack([s[1] for s in samples])
            m = torch.stack([s[2] for s in samples])
            n_lab = len(samples)
            if unl and args.unlabeled_per_step > 0:
                pick = order_rng.integers(0, len(unl), args.unlabeled_per_step)
                rgb = torch.cat([rgb, torch.stack([sampler.sample(unl[j])[0] for j in pick])])
            rgb, d, m = rgb.to(device), d.to(device), m.to(device)
            target = (near / d.clamp_min(1e-6)).clamp(0.001, 1.0)
            pred = model(to_space(rgb, args.variant))[1]  # one forward: BatchNorm sees both kinds
            up = torch.nn.functional.interpolate(pred[:n_lab], size=(h, w), mode="bilinear", align_corners=True)
            loss, terms = losses.combined(up, target, m, rgb[:n_lab], tau, args.deltas, args.alpha, args.lam)
            if rgb.shape[0] > n_lab:
                lu, tu = losses.combined(pred[n_lab:], None, None, rgb[n_lab:], tau, args.deltas)
                loss = loss + lu
                terms["domain_unlabeled"] = tu["domain"]
            spread = seen["logits"].var(dim=1).mean()
            if args.logit_penalty > 0:
                loss = loss + args.logit_penalty * spread
            terms["logit_std"] = float(spread.detach().sqrt())
            if args.stability > 0:
                # A second forward on the batch with imperceptible noise added; penalising the
                # change makes the map a smooth function of its input (stability training),
                # which INT8 rounding inside the network also needs.
                a = args.stability_noise / 255.0
                noisy = (rgb + (torch.rand_like(rgb) * 2 - 1) * a).clamp(0, 1)
                moved = (model(to_space(noisy, args.variant))[1] - pred).pow(2).mean()
                loss = loss + args.stability * moved
                terms["stability"] = float(moved.detach())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if args.clip_grad > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip_grad)
            opt.step()
            step += 1
            done += 1
            terms["loss"] = float(loss.detach())
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            if tqdm:
                bar.set_postfix(loss=f"{terms['loss']:.4f}")
            if args.time_budget and time.time() - t_start > args.time_budget * 60:
                stopped = True
                break
        train_terms = {k: v / max(1, done) for k, v in sums.items()}
        vm = validate(model, val, args, device, tau, near) if val else {}
        score = vm.get("abs_rel", train_terms.get("loss", math.inf))
        entry = {"epoch": epoch + 1, "step": step, "elapsed_s": round(time.time() - t_start, 1), "train": train_terms, "val": vm}
        log["epochs"].append(entry)
        # (the stability term is ~1e-5: fixed-point would print it as 0.0000)
        msg = " ".join(f"{k} {v:.4f}" if abs(v) >= 1e-3 or v == 0 else f"{k} {v:.3e}" for k, v in train_terms.items())
        vmsg = " ".join(f"{k} {vm[k]:.4f}" for k in ("loss", "abs_rel", "rmse", "delta1", "pred_std") if k in vm)
        print(f"epoch {epoch + 1}: train {msg} | val {vmsg or '-'} | {entry['elapsed_s']:.0f}s", flush=True)
        torch.save(model.state_dict(), os.path.join(args.out, "last.pth"))
        if score < best:
            best = score
            torch.save(model.state_dict(), os.path.join(args.out, "best.pth"))
            log["best_epoch"] = epoch + 1
        with open(os.path.join(args.out, "train.json"), "w") as f:
            json.dump(log, f, indent=1)
        if stopped:
            print(f"time budget of {args.time_budget} min reached after step {step}")
            break
    log["wall_s"] = round(time.time() - t_start, 1)
    with open(os.path.join(args.out, "train.json"), "w") as f:
        json.dump(log, f, indent=1)
    print(f"done in {log['wall_s']:.0f}s; checkpoints in {args.out} (best epoch {log.get('best_epoch')})")
    return 0


def losses_default(key: str) -> float:
    return {"chi2": 0.3, "data": 0.6, "domain": 0.1}[key]


if __name__ == "__main__":
    sys.exit(main())
