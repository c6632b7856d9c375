"""The STEP network: backbone, target-state encoding, GMSP, the transformer model predictor
with the cache-contract mask, and the four heads (box/keypoint localisers, box regressor, OMRA).

Three entry points share one set of weights:

* :meth:`StepNet.forward` — training: 2 memory crops + 1 test crop per sample.
* :meth:`StepNet.memory_forward` — the memory graph: memory features + box encodings ->
  the cache (per-layer memory keys/values and the predicted target-model weights).
* :meth:`StepNet.frame_forward` — the per-frame graph: test crop + cache -> score maps,
  box LTRB, keypoint offsets, and the crop's features (reused if it becomes memory).

With ``encoder="masked"`` memory tokens never attend to test tokens and the decoder reads
memory only, so the cached path equals the full forward exactly (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from .backbone import build_backbone, freeze_backbone, set_frozen_bn_eval
from .fine_branch import keep_frozen_in_eval, own_fine_blocks
from .transformer import DecoderLayer, EncoderLayer, sine_position_encoding


@dataclass
class NetConfig:
    """Architecture of one STEP network (serialised into checkpoints and configs)."""

    num_keypoints: int = 13
    crop_size: int = 224
    stride: int = 16
    d_model: int = 128
    num_heads: int = 4
    num_layers: int = 2
    num_decoder_layers: int = 1
    ffn_dim: int = 256
    encoder: str = "masked"  # "masked" (cacheable) or "joint" (the paper's unmasked encoder)
    backbone: str = "lite0"
    backbone_weights: str | None = None
    backbone_train_from: int = 99  # first trainable backbone stage; >= len(stages) = frozen
    tower_width: int = 64
    # Width of the keypoint towers on the stride-8 grid (kp_loc, OMRA's first tower and its
    # output tower; 0: tower_width). They are most of the frame graph's FLOPs (issue 22).
    kp_tower_width: int = 0
    omra_map_width: int = 32
    gmsp_width: int = 64
    gmsp_upsample: int = 2
    kp_stride: int = 16  # 8: keypoint maps/offsets from stride-8 trunk features fused in (FPN)
    kp_trunk: str = "shared"  # "own": the keypoint branch has its own copy of the stride-8 blocks
    num_memory: int = 2
    norm_mean: float = 127.0
    norm_std: float = 128.0
    # Crop size the weights learnt at (0: crop_size). Another crop size at the same pixel
    # scale then keeps the meaning of LTRB, offsets (normalised by the crop size) and cell
    # positions, so v5's weights run at crop 192 unchanged (issue 22).
    trained_crop: int = 0

    @property
    def feature_size(self) -> int:
        return self.crop_size // self.stride

    @property
    def norm_ratio(self) -> float:
        """trained_crop / crop_size: graph LTRB and offsets are rescaled by it."""
        return (self.trained_crop or self.crop_size) / self.crop_size

    @property
    def kp_size(self) -> int:
        """Side of the keypoint score/offset maps (finer than the feature grid when fused)."""
        return self.crop_size // self.kp_stride

    @property
    def fine(self) -> bool:
        return self.kp_stride < self.stride


def _cnr(cin: int, cout: int) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU()]


def _tower(cin: int, width: int, n: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(n):
        layers += _cnr(cin if i == 0 else width, width)
    return nn.Sequential(*layers)


def _attend(z: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Weights (B, n, d) applied to features (B, d, H, W) -> maps (B, n, H, W).

    One batched MatMul: onnxruntime ran the equivalent Einsum at 3 GFLOP/s (issue 22).
    """
    return (w @ z.flatten(2)).reshape(w.shape[0], w.shape[1], z.shape[2], z.shape[3])


def _conv_params(head: nn.Sequential, i: int = -1) -> tuple[torch.Tensor, torch.Tensor]:
    """Weight and bias of the conv at ``head[i]`` (typed: a Sequential yields plain Modules)."""
    conv = head[i]
    assert isinstance(conv, nn.Conv2d) and conv.bias is not None
    return conv.weight, conv.bias


class StepNet(nn.Module):
    """STEP: memory of past frames -> target-model weights -> box + keypoints on the test frame."""

    pos: torch.Tensor  # the sine position encoding, a non-persistent buffer

    def __init__(self, cfg: NetConfig, pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.bf16_backbone = False  # training speed option; export and parity run in fp32
        self.keypoints_only = False  # set by fine_branch.freeze_box_path
        self.fine_blocks: nn.Module | None = None  # kp_trunk = "own": the branch's own blocks
        d, k, hw = cfg.d_model, cfg.num_keypoints, cfg.feature_size
        self.backbone = build_backbone(cfg.backbone, cfg.backbone_weights, pretrained)
        freeze_backbone(self.backbone, cfg.backbone_train_from)
        self.proj = nn.Sequential(
            nn.Conv2d(self.backbone.out_channels, d, 1, bias=False), nn.BatchNorm2d(d)
        )
        # Target-state encoding (paper Eq. 4).
        self.psi_b = nn.Sequential(
            nn.Conv2d(4, d // 4, 1),
            nn.ReLU(),
            nn.Conv2d(d // 4, d, 1),
            nn.ReLU(),
            nn.Conv2d(d, d, 1),
        )
        self.phi_loc = nn.Parameter(torch.randn(d) * 0.1)
        self.phi_kp = nn.Parameter(torch.randn(k, d) * 0.1)
        self.phi_test = nn.Parameter(torch.randn(d) * 0.1)
        # GMSP: 2 conv + 2 deconv blocks -> k soft maps at gmsp_upsample x the feature size.
        g, up = cfg.gmsp_width, cfg.gmsp_upsample
        self.gmsp = nn.Sequential(
            *_cnr(d, g),
            *_cnr(g, g),
            nn.ConvTranspose2d(g, g, 4 if up >= 2 else 3, 2 if up >= 2 else 1, 1, bias=False),
            nn.BatchNorm2d(g),
            nn.ReLU(),
            nn.ConvTranspose2d(g, g, 4 if up >= 4 else 3, 2 if up >= 4 else 1, 1, bias=False),
            nn.BatchNorm2d(g),
            nn.ReLU(),
            nn.Conv2d(g, k, 1),
        )
        self.register_buffer(
            "pos",
            sine_position_encoding(d, hw, hw, (cfg.trained_crop or cfg.crop_size) // cfg.stride),
            persistent=False,
        )
        self.encoder = nn.ModuleList(
            [EncoderLayer(d, cfg.num_heads, cfg.ffn_dim) for _ in range(cfg.num_layers)]
        )
        self.decoder = nn.ModuleList(
            [DecoderLayer(d, cfg.num_heads, cfg.ffn_dim) for _ in range(cfg.num_decoder_layers)]
        )
        self.query = nn.Parameter(torch.randn(1, d) * 0.1)
        self.query_pos = nn.Parameter(torch.randn(1, d) * 0.1)
        # Per-task projections of the predicted weight vector.
        self.w_loc = nn.Linear(d, d)
        self.w_kloc = nn.Linear(d, k * d)
        self.w_br = nn.Linear(d, d)
        self.w_kp = nn.Linear(d, d)
        tw, mw, kw = cfg.tower_width, cfg.omra_map_width, cfg.kp_tower_width or cfg.tower_width
        self.box_loc = nn.Sequential(*_tower(1, 16, 2), nn.Conv2d(16, 1, 3, padding=1))
        self.kp_loc = nn.Sequential(*_tower(k, kw, 2), nn.Conv2d(kw, k, 3, padding=1))
        self.box_reg = nn.Sequential(*_tower(d, tw, 3), nn.Conv2d(tw, 4, 3, padding=1))
        self.omra_t1 = _tower(d, kw, 3)
        self.omra_t2 = _tower(k, mw, 4)
        self.omra_out = nn.Sequential(*_tower(kw + mw, kw, 3), nn.Conv2d(kw, 2 * k, 3, padding=1))
        if cfg.fine:
            if cfg.stride // cfg.kp_stride != 2 or not hasattr(self.backbone, "fine_channels"):
                raise ValueError("kp_stride must be stride / 2 (8 with the stride-16 trunks)")
            # FPN-style lateral path: stride-8 trunk features added to the upsampled encoded
            # test features; BatchNorm starts at zero so the fused map starts as the upsample.
            if cfg.kp_trunk == "own":
                self.fine_blocks = own_fine_blocks(self.backbone)
            self.lateral = nn.Sequential(
                nn.Conv2d(self.backbone.fine_channels, d, 3, padding=1, bias=False),
                nn.BatchNorm2d(d),
            )
        with torch.no_grad():  # start LTRB near a quarter of the crop, offsets near zero
            box_w, box_b = _conv_params(self.box_reg)
            box_b.fill_(math.log(0.25))
            box_w.mul_(0.1)
            kom_w, kom_b = _conv_params(self.omra_out)
            kom_w.mul_(0.1)
            kom_b.zero_()
            if cfg.fine:
                bn = self.lateral[1]
                assert isinstance(bn, nn.BatchNorm2d)
                bn.weight.zero_()

    # ----------------------------------------------------------------- pieces
    def _encoder_layers(self) -> list[EncoderLayer]:
        """The encoder's layers, typed (a ModuleList yields plain Modules; all are these)."""
        return cast(list[EncoderLayer], list(self.encoder))

    def train(self, mode: bool = True) -> StepNet:
        super().train(mode)
        set_frozen_bn_eval(self.backbone)
        keep_frozen_in_eval(self)
        return self

    def features(self, crops: torch.Tensor) -> torch.Tensor:
        """uint8 or float32 (N, S, S, 3) BGR crops (pixel values) -> features X (N, d, H, W)."""
        return self.features_multi(crops)[0]

    def features_multi(self, crops: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Crops -> (X (N, d, H, W), the keypoint branch's stride-8 features (N, C8, 2H, 2W))."""
        x, tap = self._trunk(crops)
        return x, self._fine(tap)

    def _fine(self, tap: torch.Tensor) -> torch.Tensor:
        """Trunk tap -> stride-8 features: the tap itself, or the branch's own blocks on it."""
        return tap if self.fine_blocks is None else self.fine_blocks(tap)

    def _trunk(self, crops: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = crops.permute(0, 3, 1, 2).float().flip(1)  # NHWC BGR -> NCHW RGB
        x = (x - self.cfg.norm_mean) / self.cfg.norm_std
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.bf16_backbone):
            fine, y = self.backbone.forward_multi(x, self.cfg.backbone_train_from)
        return self.proj(y.float()), fine.float()

    def gmsp_maps(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """GMSP soft maps at full resolution (N, k, G, G) and pooled to (N, k, H, W)."""
        full = self.gmsp(x)
        up = self.cfg.gmsp_upsample
        return full, (F.avg_pool2d(full, up) if up > 1 else full)

    def encode_memory(self, x, bom, bgm, kmaps) -> torch.Tensor:
        """Eq. 4: f = X + Psi_b(B_om) + phi_loc B_gm + sum_j phi_kp[j] K_gmsp_hat[j] -> tokens."""
        r = self.cfg.norm_ratio
        f = x + self.psi_b(bom if r == 1.0 else bom / r)
        f = f + bgm[:, None] * self.phi_loc[None, :, None, None]
        f = f + (self.phi_kp.t() @ kmaps.flatten(2)).reshape(f.shape)  # sum_j phi_kp[j] K[j]
        return f.flatten(2).transpose(1, 2)  # (N, HW, d)

    def predict_weights(self, mem: torch.Tensor, pos_m: torch.Tensor) -> torch.Tensor:
        """Decoder over the encoded memory -> (B, 3 + k, d): w_loc, w_br, w_kp, w_kloc[0..k)."""
        b, d = mem.shape[0], self.cfg.d_model
        q = self.query.expand(b, -1, -1)
        qpos = self.query_pos.expand(b, -1, -1)
        for layer in self.decoder:
            q = layer(q, qpos, mem, pos_m)
        w = q[:, 0]
        kl = self.w_kloc(w).reshape(b, self.cfg.num_keypoints, d)
        return torch.cat(
            [self.w_loc(w)[:, None], self.w_br(w)[:, None], self.w_kp(w)[:, None], kl], 1
        )

    def heads(
        self,
        z: torch.Tensor,
        w: torch.Tensor,
        test_kmaps: torch.Tensor,
        fine: torch.Tensor | None = None,
        test_full: torch.Tensor | None = None,
    ):
        """Heads on encoded test features z (B, d, H, W) with weights w (B, 3 + k, d).

        With the fine branch, the keypoint localiser and OMRA run on z upsampled to the
        keypoint grid plus the lateral stride-8 features, and OMRA's second tower reads the
        full-resolution GMSP maps; the box heads stay on z.
        """
        scale = self.cfg.d_model**-0.5
        att = _attend(z, w * scale)
        a_loc, a_br = att[:, 0:1], att[:, 1:2]
        bgm = (a_loc + self.box_loc(a_loc))[:, 0]
        r = self.cfg.norm_ratio
        ltrb = torch.exp(self.box_reg(a_br * z).clamp(max=5.0))
        ltrb = ltrb if r == 1.0 else ltrb * r
        zk, kmaps = z, test_kmaps
        if self.cfg.fine:
            n = self.cfg.kp_size
            zk = F.interpolate(z, size=(n, n), mode="bilinear", align_corners=False)
            zk = zk + self.lateral(fine)
            same = self.cfg.feature_size * self.cfg.gmsp_upsample == n  # static, for tracing
            if test_full is None:
                raise ValueError("the fine branch needs the full-resolution GMSP maps")
            kmaps = (
                test_full
                if same
                else F.interpolate(test_full, size=(n, n), mode="bilinear", align_corners=False)
            )
            att_k = _attend(zk, w[:, 2:] * scale)
            a_kp, a_kloc = att_k[:, 0:1], att_k[:, 1:]
        else:
            a_kp, a_kloc = att[:, 2:3], att[:, 3:]
        kgm = a_kloc + self.kp_loc(a_kloc)
        t = torch.cat([self.omra_t1(a_kp * zk), self.omra_t2(kmaps)], dim=1)
        kom = self.omra_out(t)
        kom = kom if r == 1.0 else kom * r
        return {"bgm": bgm, "kgm": kgm, "ltrb": ltrb, "kom": kom}

    def _mem_tokens(self, mem_feat, mem_bom, mem_bgm):
        """Memory features (B, M, d, H, W) + encodings -> tokens (B, M*HW, d), GMSP full maps."""
        b, m = mem_feat.shape[:2]
        x = mem_feat.flatten(0, 1)
        full, pooled = self.gmsp_maps(x)
        tok = self.encode_memory(x, mem_bom.flatten(0, 1), mem_bgm.flatten(0, 1), pooled)
        return tok.reshape(b, m * tok.shape[1], -1), full

    def _pos(self, m: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.pos.repeat(m, 1)[None], self.pos[None]

    def _test_tokens(self, x: torch.Tensor) -> torch.Tensor:
        return (x + self.phi_test[None, :, None, None]).flatten(2).transpose(1, 2)

    def _heads_from_tokens(self, test_tok, w, test_gmsp, test_fine=None):
        b, hw = test_tok.shape[0], self.cfg.feature_size
        z = test_tok.transpose(1, 2).reshape(b, -1, hw, hw)
        full, pooled = test_gmsp
        return self.heads(z, w, pooled, test_fine, full)

    # ------------------------------------------------------------- entry points
    def forward(self, mem_crops, mem_bom, mem_bgm, test_crop) -> dict[str, torch.Tensor]:
        """Training forward. mem_crops (B, M, S, S, 3), test_crop (B, S, S, 3) uint8 BGR."""
        b, m = mem_crops.shape[:2]
        feats, tap = self._trunk(torch.cat([mem_crops.flatten(0, 1), test_crop], dim=0))
        mem_feat = feats[: b * m].reshape(b, m, *feats.shape[1:])
        test_x, test_fine = feats[b * m :], self._fine(tap[b * m :])  # memory needs no fine maps
        mem_tok, mem_gmsp = self._mem_tokens(mem_feat, mem_bom, mem_bgm)
        test_gmsp = self.gmsp_maps(test_x)
        test_tok = self._test_tokens(test_x)
        pos_m, pos_t = self._pos(m)
        if self.cfg.encoder == "joint":
            mem_out, test_tok = self._joint_encode(mem_tok, test_tok, pos_m, pos_t)
        else:
            mem_out = mem_tok
            for layer in self._encoder_layers():
                k, v = layer.memory_kv(mem_out, pos_m)
                test_tok = layer.forward_test(test_tok, pos_t, k, v)
                mem_out = layer.forward_memory(mem_out, pos_m, (k, v))
        w = self.predict_weights(mem_out, pos_m)
        out = self._heads_from_tokens(test_tok, w, test_gmsp, test_fine)
        out["gmsp_mem"] = mem_gmsp.reshape(b, m, *mem_gmsp.shape[1:])
        return out

    def _joint_encode(self, mem_tok, test_tok, pos_m, pos_t, mask=None):
        tm = mem_tok.shape[1]
        x = torch.cat([mem_tok, test_tok], dim=1)
        pos = torch.cat([pos_m, pos_t], dim=1)
        for layer in self._encoder_layers():
            x = layer.forward_full(x, pos, mask)
        return x[:, :tm], x[:, tm:]

    def block_mask(self, tm: int, tt: int) -> torch.Tensor:
        """Additive mask of the cache contract: memory rows may not see test columns."""
        mask = torch.zeros(tm + tt, tm + tt)
        mask[:tm, tm:] = float("-inf")
        return mask

    def forward_full_masked(
        self, mem_feat, mem_bom, mem_bgm, test_x, test_fine=None
    ) -> dict[str, torch.Tensor]:
        """Reference: one concatenated sequence through the encoder with the block mask."""
        m = mem_feat.shape[1]
        mem_tok, _ = self._mem_tokens(mem_feat, mem_bom, mem_bgm)
        test_tok = self._test_tokens(test_x)
        pos_m, pos_t = self._pos(m)
        mask = None
        if self.cfg.encoder == "masked":
            mask = self.block_mask(mem_tok.shape[1], test_tok.shape[1])
        mem_out, test_out = self._joint_encode(mem_tok, test_tok, pos_m, pos_t, mask)
        w = self.predict_weights(mem_out, pos_m)
        return self._heads_from_tokens(test_out, w, self.gmsp_maps(test_x), test_fine)

    def memory_forward(self, mem_feat, mem_bom, mem_bgm) -> dict[str, torch.Tensor]:
        """Memory graph: (B, M, d, H, W) features + encodings -> cache.

        masked: mem_k, mem_v (B, L, M*HW, d) per-layer keys/values and weights (B, 3+k, d).
        joint: the encoded memory tokens mem_tok (B, M*HW, d); the frame graph does the rest.
        """
        m = mem_feat.shape[1]
        mem_tok, _ = self._mem_tokens(mem_feat, mem_bom, mem_bgm)
        if self.cfg.encoder == "joint":
            return {"mem_tok": mem_tok}
        pos_m, _ = self._pos(m)
        ks, vs = [], []
        for layer in self._encoder_layers():
            k, v = layer.memory_kv(mem_tok, pos_m)
            ks.append(k)
            vs.append(v)
            mem_tok = layer.forward_memory(mem_tok, pos_m, (k, v))
        return {
            "mem_k": torch.stack(ks, 1),
            "mem_v": torch.stack(vs, 1),
            "weights": self.predict_weights(mem_tok, pos_m),
        }

    def frame_forward(self, crop: torch.Tensor, **cache: torch.Tensor) -> dict[str, torch.Tensor]:
        """Frame graph: test crop (B, S, S, 3) uint8 BGR + cache -> maps and the crop's features."""
        x, fine = self.features_multi(crop)
        test_gmsp = self.gmsp_maps(x)
        test_tok = self._test_tokens(x)
        m = self.cfg.num_memory
        pos_m, pos_t = self._pos(m)
        if self.cfg.encoder == "joint":
            mem_out, test_tok = self._joint_encode(cache["mem_tok"], test_tok, pos_m, pos_t)
            w = self.predict_weights(mem_out, pos_m)
        else:
            for i, layer in enumerate(self._encoder_layers()):
                test_tok = layer.forward_test(
                    test_tok, pos_t, cache["mem_k"][:, i], cache["mem_v"][:, i]
                )
            w = cache["weights"]
        out = self._heads_from_tokens(test_tok, w, test_gmsp, fine)
        out["feat"] = x
        return out
