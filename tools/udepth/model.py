"""UDepth network definition with the authors' parameter names.

Layout of the state dict (the names are the contract with the published checkpoints):

- ``encoder.original_model.*`` — a MobileNetV2 (width 1.0) laid out exactly as torchvision's
  ``mobilenet_v2`` (``features.0`` … ``features.18`` and ``classifier.1``; the classifier is
  unused by the forward pass but present in the checkpoints);
- ``decoder.*`` — 1×1 ``conv2`` (1280→768, padding 1), six ``up0``…``up5`` blocks of two 3×3
  convolutions with LeakyReLU(0.2), and an unused ``conv3``;
- ``adaptive_bins_layer.*`` — the mViT head: 16×16 patch embedding, 500 learnt positional
  encodings, 4 post-norm transformer layers (48 wide, 4 heads, feed-forward 1024), a 3×3
  conv, and a 3-layer MLP regressing 80 bin widths;
- ``conv_out.0`` — the 1×1 conv (48→80) whose softmax over bins weights the bin centres.

The forward pass returns ``(bin_edges [N, 81], depth [N, 1, H/2, W/2])`` as the authors'
network does. ``head="fused"`` swaps only the final bin-weighting for an algebraically
equal form that is cheaper in ONNX Runtime (see ``_fused_head``); the parameters are the same.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import nn

N_BINS = 80
MIN_VAL = 0.001
MAX_VAL = 1.0
QUERY_CHANNELS = 48
EMBED_DIM = 48
PATCH = 16
N_HEADS = 4
N_LAYERS = 4
FF_DIM = 1024
N_POS = 500

# ---------------------------------------------------------------- MobileNetV2 encoder


class ConvBNAct(nn.Sequential):
    """conv → BN → ReLU6; indices 0, 1, 2 give torchvision's ``*.0``/``*.1`` names."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1, groups: int = 1):
        pad = (kernel - 1) // 2
        super().__init__(
            nn.Conv2d(cin, cout, kernel, stride, pad, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU6(inplace=False),
        )


class InvertedResidual(nn.Module):
    """MobileNetV2 block; its layers live in ``conv`` as in torchvision."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int):
        super().__init__()
        hidden = cin * expand
        self.use_res_connect = stride == 1 and cin == cout
        layers: list[nn.Module] = []
        if expand != 1:
            layers.append(ConvBNAct(cin, hidden, kernel=1))
        layers += [
            ConvBNAct(hidden, hidden, stride=stride, groups=hidden),
            nn.Conv2d(hidden, cout, 1, 1, 0, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.conv = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        return x + y if self.use_res_connect else y


class MobileNetV2(nn.Module):
    # (expansion t, channels c, repeats n, first stride s) — the paper's table 2
    SETTINGS = (
        (1, 16, 1, 1),
        (6, 24, 2, 2),
        (6, 32, 3, 2),
        (6, 64, 4, 2),
        (6, 96, 3, 1),
        (6, 160, 3, 2),
        (6, 320, 1, 1),
    )

    def __init__(self, num_classes: int = 1000):
        super().__init__()
        cin = 32
        feats: list[nn.Module] = [ConvBNAct(3, cin, stride=2)]
        for t, c, n, s in self.SETTINGS:
            for i in range(n):
                feats.append(InvertedResidual(cin, c, s if i == 0 else 1, t))
                cin = c
        feats.append(ConvBNAct(cin, 1280, kernel=1))
        self.features = nn.Sequential(*feats)
        # Unused by UDepth's forward but part of the checkpoints (strict loading needs it).
        self.classifier = nn.Sequential(nn.Dropout(0.2), nn.Linear(1280, num_classes))


class Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.original_model = MobileNetV2()

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        # The decoder taps intermediate outputs: feats[k + 1] is the output of features[k].
        feats = [x]
        for layer in self.original_model.features:
            feats.append(layer(feats[-1]))
        return feats


# ---------------------------------------------------------------- decoder


def upsample_to(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """The authors' ``F.interpolate(x, size=[h, w], mode="bilinear", align_corners=True)``,
    with the same values, written so that the ONNX export of a fixed input size has no
    shape arithmetic where it can do without: at the same size the resize is the identity
    (``up1`` of a 640×480 network) and is dropped; an exact 2× (``up2``–``up5``) is exported
    with constant scales, which lets ONNX Runtime run it in its blocked NCHWc layout next to
    the convolutions instead of reordering a 240×320×112 tensor (fp32 graph 1.06×, docs/models.md §7.1).
    With ``align_corners`` the sampling grid depends only on the input and output sizes, so
    ``scale_factor=2`` and ``size=[2h, 2w]`` give the same numbers."""
    if (h, w) == (x.shape[2], x.shape[3]):
        return x
    if (h, w) == (2 * x.shape[2], 2 * x.shape[3]):
        return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=True)
    return F.interpolate(x, size=[h, w], mode="bilinear", align_corners=True)


class UpSample(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.convA = nn.Conv2d(cin, cout, 3, 1, 1)
        self.leakyreluA = nn.LeakyReLU(0.2)
        self.convB = nn.Conv2d(cout, cout, 3, 1, 1)
        self.leakyreluB = nn.LeakyReLU(0.2)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = upsample_to(x, skip.shape[2], skip.shape[3])
        y = self.leakyreluA(self.convA(torch.cat([up, skip], dim=1)))
        return self.leakyreluB(self.convB(y))


class Decoder(nn.Module):
    def __init__(self, num_features: int = 1280, width: float = 0.6):
        super().__init__()
        f = int(num_features * width)  # 768
        # padding=1 on a 1×1 kernel grows the map by 2 px; kept because the weights expect it
        self.conv2 = nn.Conv2d(num_features, f, 1, 1, 1)
        self.up0 = UpSample(f + 320, f // 2)
        self.up1 = UpSample(f // 2 + 160, f // 2)
        self.up2 = UpSample(f // 2 + 64, f // 4)
        self.up3 = UpSample(f // 4 + 32, f // 8)
        self.up4 = UpSample(f // 8 + 24, f // 8)
        self.up5 = UpSample(f // 8 + 16, f // 16)
        self.conv3 = nn.Conv2d(f // 16, 1, 3, 1, 1)  # unused by the forward pass

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        b0, b1, b2, b3, b4, b5, b6 = (feats[i] for i in (2, 4, 6, 9, 15, 18, 19))
        x = self.conv2(b6)
        x = self.up0(x, b5)
        x = self.up1(x, b4)
        x = self.up2(x, b3)
        x = self.up3(x, b2)
        x = self.up4(x, b1)
        return self.up5(x, b0)


# ---------------------------------------------------------------- mViT adaptive bins


class SelfAttention(nn.Module):
    """Multi-head self-attention with nn.MultiheadAttention's parameter names.

    Written out with plain matmuls so that tracing never takes PyTorch's fused fast path and
    the ONNX graph is made of standard operators.
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: [N, S, E]
        n, s, e = x.shape
        hd = e // self.heads
        qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias)
        qkv = qkv.reshape(n, s, 3, self.heads, hd).permute(2, 0, 3, 1, 4)  # 3, N, H, S, hd
        q, k, v = qkv[0], qkv[1], qkv[2]
        att = torch.softmax(torch.matmul(q * (1.0 / math.sqrt(hd)), k.transpose(-1, -2)), dim=-1)
        y = torch.matmul(att, v).permute(0, 2, 1, 3).reshape(n, s, e)
        return self.out_proj(y)


class EncoderLayer(nn.Module):
    """Post-norm transformer layer (nn.TransformerEncoderLayer defaults, ReLU, eps 1e-5)."""

    def __init__(self, dim: int, heads: int, ff: int):
        super().__init__()
        self.self_attn = SelfAttention(dim, heads)
        self.linear1 = nn.Linear(dim, ff)
        self.linear2 = nn.Linear(ff, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.norm1(x + self.self_attn(x))
        return self.norm2(x + self.linear2(F.relu(self.linear1(x))))


class TransformerEncoder(nn.Module):
    def __init__(self, dim: int, heads: int, ff: int, layers: int):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(dim, heads, ff) for _ in range(layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x)
        return x


class PatchTransformerEncoder(nn.Module):
    def __init__(self, cin: int, patch: int, dim: int, heads: int):
        super().__init__()
        self.transformer_encoder = TransformerEncoder(dim, heads, FF_DIM, N_LAYERS)
        self.embedding_convPxP = nn.Conv2d(cin, dim, patch, patch, 0)
        self.positional_encodings = nn.Parameter(torch.rand(N_POS, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Returns the token sequence as [N, S, E] (the authors keep S, N, E; same values)."""
        emb = self.embedding_convPxP(x).flatten(2)  # N, E, S
        s = emb.shape[2]
        emb = emb + self.positional_encodings[:s, :].T.unsqueeze(0)
        return self.transformer_encoder(emb.permute(0, 2, 1))


class MViT(nn.Module):
    def __init__(self, cin: int, n_query: int, patch: int, dim_out: int, dim: int, heads: int = N_HEADS):
        super().__init__()
        self.n_query_channels = n_query
        self.patch_transformer = PatchTransformerEncoder(cin, patch, dim, heads)
        self.conv3x3 = nn.Conv2d(cin, dim, 3, 1, 1)
        self.regressor = nn.Sequential(
            nn.Linear(dim, 256),
            nn.LeakyReLU(),
            nn.Linear(256, 256),
            nn.LeakyReLU(),
            nn.Linear(256, dim_out),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns (normalised bin widths [N, bins], queries [N, Q, E], conv3x3 features)."""
        tgt = self.patch_transformer(x)  # N, S, E
        feat = self.conv3x3(x)
        head, queries = tgt[:, 0, :], tgt[:, 1 : self.n_query_channels + 1, :]
        y = torch.relu(self.regressor(head)) + 0.1  # norm = "linear"
        return y / y.sum(dim=1, keepdim=True), queries, feat


# ---------------------------------------------------------------- UDepth


class UDepth(nn.Module):
    HEADS = ("reference", "fused")

    def __init__(self, head: str = "reference"):
        super().__init__()
        if head not in self.HEADS:
            raise ValueError(f"head must be one of {self.HEADS}, got {head!r}")
        self.head = head
        self.min_val = MIN_VAL
        self.max_val = MAX_VAL
        self.encoder = Encoder()
        self.adaptive_bins_layer = MViT(QUERY_CHANNELS, QUERY_CHANNELS, PATCH, N_BINS, EMBED_DIM)
        self.decoder = Decoder()
        self.conv_out = nn.Sequential(nn.Conv2d(QUERY_CHANNELS, N_BINS, 1, 1, 0), nn.Softmax(dim=1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        unet = self.decoder(self.encoder(x))
        widths_normed, queries, feat = self.adaptive_bins_layer(unet)
        widths = (self.max_val - self.min_val) * widths_normed
        widths = F.pad(widths, (1, 0), mode="constant", value=self.min_val)
        edges = torch.cumsum(widths, dim=1)
        centers = 0.5 * (edges[:, :-1] + edges[:, 1:])  # N, bins
        if self.head == "fused":
            return edges, self._fused_head(feat, queries, centers)
        return edges, self._reference_head(feat, queries, centers)

    def _reference_head(self, feat, queries, centers):
        """The authors' order: per-pixel dot product → 1×1 conv → softmax over channels."""
        n, c, h, w = feat.shape
        ram = torch.matmul(feat.reshape(n, c, h * w).permute(0, 2, 1), queries.permute(0, 2, 1))
        ram = ram.permute(0, 2, 1).reshape(n, queries.shape[1], h, w)
        probs = self.conv_out(ram)
        return torch.sum(probs * centers.reshape(n, -1, 1, 1), dim=1, keepdim=True)

    def _fused_head(self, feat, queries, centers):
        """Same value, cheaper graph.

        The dot product with the queries and the 1×1 conv are both linear per pixel, so they
        fold into one [E, bins] matrix per image; the logits come out pixel-major, so the
        softmax runs on the last (contiguous) axis, and the centre-weighted sum is a MatMul.
        """
        n, c, h, w = feat.shape
        conv = self.conv_out[0]
        wmat = conv.weight.reshape(conv.weight.shape[0], -1)  # bins, Q
        k_eff = torch.matmul(queries.permute(0, 2, 1), wmat.t())  # N, E, bins
        pix = feat.reshape(n, c, h * w).permute(0, 2, 1)  # N, HW, E
        logits = torch.matmul(pix, k_eff) + conv.bias  # N, HW, bins
        probs = torch.softmax(logits, dim=-1)
        pred = torch.matmul(probs, centers.unsqueeze(-1))  # N, HW, 1
        return pred.reshape(n, 1, h, w)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def random_init(model: UDepth, seed: int) -> UDepth:
    """Deterministic stand-in weights (torchvision-style init), for proving the path only."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.Conv2d):
                # fan-in scaling keeps activations O(1) through the BN-free decoder
                fan_in = m.in_channels * m.kernel_size[0] * m.kernel_size[1] // m.groups
                m.weight.normal_(0.0, math.sqrt(2.0 / fan_in), generator=g)
                if m.bias is not None:
                    m.bias.zero_()
            elif isinstance(m, (nn.BatchNorm2d, nn.LayerNorm)):
                m.weight.fill_(1.0)
                m.bias.zero_()
            elif isinstance(m, nn.Linear):
                bound = 1.0 / math.sqrt(m.in_features)
                m.weight.uniform_(-bound, bound, generator=g)
                m.bias.uniform_(-bound, bound, generator=g)
            elif isinstance(m, SelfAttention):
                bound = math.sqrt(6.0 / (m.in_proj_weight.shape[0] + m.in_proj_weight.shape[1]))
                m.in_proj_weight.uniform_(-bound, bound, generator=g)
                m.in_proj_bias.zero_()
        pe = model.adaptive_bins_layer.patch_transformer.positional_encodings
        pe.copy_(torch.rand(pe.shape, generator=g))
    return model


def _unwrap_state_dict(obj) -> OrderedDict[str, torch.Tensor]:
    """Accepts a bare state dict, a {'model'|'state_dict': ...} wrapper, and DataParallel's
    'module.' prefix — the shapes checkpoints are commonly saved in."""
    if isinstance(obj, nn.Module):
        obj = obj.state_dict()
    if isinstance(obj, dict):
        for key in ("state_dict", "model"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError("checkpoint does not contain a state dict of tensors")
    if obj and all(k.startswith("module.") for k in obj):
        obj = OrderedDict((k[len("module.") :], v) for k, v in obj.items())
    return obj


def load_checkpoint(model: UDepth, path: str) -> UDepth:
    """Loads the authors' checkpoint strictly (every name and shape must match)."""
    obj = torch.load(path, map_location="cpu", weights_only=True)
    state = _unwrap_state_dict(obj)
    result = model.load_state_dict(state, strict=True)
    del result  # strict=True raises on any missing or unexpected key
    return model
