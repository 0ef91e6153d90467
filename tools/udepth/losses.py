"""UDepth's training objective (the paper's §"Hàm mất mát mục tiêu"), in PyTorch.

All three terms work in the network's output space: a relative map in [0.001, 1] where larger
means nearer (``tools/train_udepth.py`` turns metric ground truth into that space first).

- ``chi2_loss``: ``L_χ² = 1/N Σ (d_i − d̂_i)²`` over the valid pixels;
- ``data_loss``: the scale-invariant log loss ``L_data = α·sqrt(1/N Σ t_i² − λ/N² (Σ t_i)²)``,
  ``t = log d̂ − log d``, λ = 0.85, α = 10 (the paper, after AdaBins);
- ``domain_loss``: the domain projection ``d̄(x) = τ0 + τ1·R(x) + τ2·M(x)`` (``M = max(G, B)``)
  against the *prediction*, ``mean((d̄ − d̂)²)``, with τ fitted by least squares on ground truth
  (``fit_tau``) or the authors' published constants (``AUTHORS_TAU``). It needs no label, so
  unlabeled images train through it alone;
- ``combined``: ``L = δ_χ²·L_χ² + δ_data·L_data + δ_domain·L_domain`` (paper: 0.3, 0.6, 0.1).

Where the authors' ``utils/loss.py`` differs (read for facts, not copied): its SILog is
``sqrt(var(g) + 0.15·mean(g)²)`` — the same ``mean(g²) − 0.85·mean(g)²`` up to the unbiased
variance's N/(N−1), but without α = 10; its domain loss interpolates the network *input* to
240×320 (nearest), reads channels 1 and 2 as G and B (on an RMI input those are M and the
luma, so its "max(G, B)" is max(M, I)), and takes the MSE against an argument named ``label``.
We follow the paper: α = 10, R and M from the RGB image, compared with the prediction (a loss
against the ground truth alone would have no gradient).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# d̄ = τ0 + τ1·R + τ2·M fitted by the authors on USOD10K (their loss module; SPEC §2's prior)
AUTHORS_TAU = (0.46353632, 0.49598983, -0.38875134)
PAPER_DELTAS = {"chi2": 0.3, "data": 0.6, "domain": 0.1}
PAPER_ALPHA = 10.0
PAPER_LAMBDA = 0.85


def chi2_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the pixels where ``mask`` is true."""
    return ((pred - target)[mask] ** 2).mean()


def data_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    alpha: float = PAPER_ALPHA,
    lam: float = PAPER_LAMBDA,
    eps: float = 1e-6,
) -> torch.Tensor:
    """Scale-invariant log loss over the masked pixels (both maps must be > 0 there).

    ``eps`` keeps the square root differentiable when the variance term reaches 0 (a
    prediction equal to the target up to scale, with λ = 1); it is below any loss that matters.
    """
    t = torch.log(pred[mask]) - torch.log(target[mask])
    n = t.numel()
    inner = (t**2).sum() / n - lam * t.sum() ** 2 / n**2
    return alpha * torch.sqrt(inner.clamp_min(0.0) + eps)


def rm_channels(rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """R and M = max(G, B) of an [N, 3, H, W] RGB batch, as [N, 1, H, W] each."""
    return rgb[:, 0:1], torch.maximum(rgb[:, 1:2], rgb[:, 2:3])


def domain_prior(rgb: torch.Tensor, tau, size: tuple[int, int], lo: float = 0.001, hi: float = 1.0) -> torch.Tensor:
    """d̄ = τ0 + τ1·R + τ2·M at ``size`` (H, W), clipped to the output range [lo, hi].

    The image is area-averaged down to ``size``. The clip matters for τ fitted on one water
    and applied to images of another (unlabeled ones): the network cannot leave [lo, hi],
    so a prior outside it would only add a constant pull to the bound.
    """
    if rgb.shape[-2:] != size:
        rgb = F.interpolate(rgb, size=size, mode="area")
    r, m = rm_channels(rgb)
    return (tau[0] + tau[1] * r + tau[2] * m).clamp(lo, hi)


def domain_loss(pred: torch.Tensor, rgb: torch.Tensor, tau) -> torch.Tensor:
    """Mean squared difference between the domain projection of ``rgb`` and ``pred``."""
    return ((domain_prior(rgb, tau, tuple(pred.shape[-2:])) - pred) ** 2).mean()


def fit_tau(rgbs: list, targets: list, masks: list) -> tuple[float, float, float]:
    """Least-squares τ minimising Σ_i,x (d_i(x) − τ0 − τ1·R_i(x) − τ2·M_i(x))² over valid pixels.

    ``rgbs``: [3, H, W] tensors; ``targets``/``masks``: [H, W] (same size as the image).
    """
    rows, ys = [], []
    for rgb, d, m in zip(rgbs, targets, masks):
        r, mm = rgb[0][m], torch.maximum(rgb[1], rgb[2])[m]
        rows.append(torch.stack([torch.ones_like(r), r, mm], dim=1).double())
        ys.append(d[m].double())
    a, y = torch.cat(rows), torch.cat(ys)
    # normal equations in float64: 3 unknowns, so this is exact enough and needs no LAPACK driver
    sol = torch.linalg.solve(a.T @ a, a.T @ y)
    return tuple(float(v) for v in sol)


def combined(
    pred: torch.Tensor,
    target: torch.Tensor | None,
    mask: torch.Tensor | None,
    rgb: torch.Tensor,
    tau,
    deltas: dict,
    alpha: float = PAPER_ALPHA,
    lam: float = PAPER_LAMBDA,
) -> tuple[torch.Tensor, dict]:
    """The weighted sum and its terms. ``target``/``mask`` None: an unlabeled batch (domain only).

    ``pred``, ``target`` and ``mask`` have one shape ([N, 1, H, W]); ``rgb`` may be larger.
    """
    terms = {}
    if target is not None and mask is not None and bool(mask.any()):
        terms["chi2"] = chi2_loss(pred, target, mask)
        terms["data"] = data_loss(pred, target, mask, alpha, lam)
    if deltas.get("domain", 0.0) > 0:
        terms["domain"] = domain_loss(pred, rgb, tau)
    total = sum(deltas.get(k, 0.0) * v for k, v in terms.items())
    if not terms:
        total = pred.sum() * 0.0
    return total, {k: float(v.detach()) for k, v in terms.items()}
