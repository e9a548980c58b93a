"""ContactFlowControlNet: a trainable copy of the first N Wan blocks driven by contact flow.

Architecture (TheDenk's Wan ControlNet scheme with our ContactFlowEncoder as the control stem):

    x_in (B, C_in, T', H', W') --patch_embedding (copy)--> tokens
    control (B, 7, T, H, W) --ContactFlowEncoder (zero-init out)--> + tokens
    tokens --block_0 (copy)--> proj_0 (zero-init Linear) --> residual_0
           --block_1 (copy)--> proj_1 (zero-init Linear) --> residual_1 ...

Residual ``j`` is added to the frozen backbone after its block ``j * stride``
(:func:`contactflow.model.backbone.wan_forward`). Both the encoder output and the per-block
projections are zero at initialization, so the backbone's prediction is unchanged until training
moves them. The branch is its own ``ModelMixin`` (saved and loaded apart from the backbone).
"""

from __future__ import annotations

import torch
from diffusers.configuration_utils import ConfigMixin, register_to_config
from diffusers.models.modeling_utils import ModelMixin
from diffusers.models.transformers.transformer_wan import (
    WanRotaryPosEmbed,
    WanTimeTextImageEmbedding,
    WanTransformerBlock,
)
from torch import nn

from contactflow.core.errors import ValidationError
from contactflow.model.backbone import embed_inputs, run_block
from contactflow.model.encoder import ContactFlowEncoder

# transformer config keys the branch copies
_COPIED = ("patch_size", "num_attention_heads", "attention_head_dim", "in_channels", "text_dim", "freq_dim",
           "ffn_dim", "cross_attn_norm", "qk_norm", "eps", "image_dim", "added_kv_proj_dim", "rope_max_seq_len",
           "pos_embed_seq_len")


class ContactFlowControlNet(ModelMixin, ConfigMixin):
    """ControlNet branch for a Wan backbone.

    Args:
        num_layers: copied blocks N.
        stride: residual ``j`` goes after backbone block ``j * stride``.
        backbone_layers: number of blocks of the backbone it was made for (checked on use).
        spatial_factor: VAE spatial factor (for the encoder's unshuffle).
        temporal_factor: VAE temporal factor.
        encoder_hidden_dim, encoder_res_blocks, position_center, depth_scale, displacement_scale:
            the ContactFlowEncoder settings.
        patch_size ... pos_embed_seq_len: the Wan transformer's config (same meaning).
    """

    _supports_gradient_checkpointing = True
    _keep_in_fp32_modules = ["rope", "time_embedder", "scale_shift_table", "norm1", "norm2", "norm3"]
    _no_split_modules = ["WanTransformerBlock"]

    @register_to_config
    def __init__(
        self,
        num_layers: int = 2,
        stride: int = 1,
        backbone_layers: int = 40,
        spatial_factor: int = 8,
        temporal_factor: int = 4,
        encoder_hidden_dim: int = 64,
        encoder_res_blocks: int = 2,
        position_center: tuple[float, float, float] = (0.0, 0.0, 1.0),
        depth_scale: float = 1.0,
        displacement_scale: float = 50.0,
        patch_size: tuple[int, ...] = (1, 2, 2),
        num_attention_heads: int = 40,
        attention_head_dim: int = 128,
        in_channels: int = 16,
        text_dim: int = 4096,
        freq_dim: int = 256,
        ffn_dim: int = 13824,
        cross_attn_norm: bool = True,
        qk_norm: str | None = "rms_norm_across_heads",
        eps: float = 1e-6,
        image_dim: int | None = None,
        added_kv_proj_dim: int | None = None,
        rope_max_seq_len: int = 1024,
        pos_embed_seq_len: int | None = None,
    ):
        super().__init__()
        inner_dim = num_attention_heads * attention_head_dim
        self.rope = WanRotaryPosEmbed(attention_head_dim, patch_size, rope_max_seq_len)
        self.patch_embedding = nn.Conv3d(in_channels, inner_dim, kernel_size=patch_size, stride=patch_size)
        self.condition_embedder = WanTimeTextImageEmbedding(
            dim=inner_dim, time_freq_dim=freq_dim, time_proj_dim=inner_dim * 6, text_embed_dim=text_dim,
            image_embed_dim=image_dim, pos_embed_seq_len=pos_embed_seq_len)
        self.blocks = nn.ModuleList([
            WanTransformerBlock(inner_dim, ffn_dim, num_attention_heads, qk_norm, cross_attn_norm, eps,
                                added_kv_proj_dim)
            for _ in range(num_layers)])
        self.control_encoder = ContactFlowEncoder(
            out_dim=inner_dim, temporal_factor=temporal_factor, spatial_factor=spatial_factor,
            patch_size=patch_size[1], hidden_dim=encoder_hidden_dim, num_res_blocks=encoder_res_blocks,
            position_center=tuple(position_center), depth_scale=depth_scale, displacement_scale=displacement_scale)
        self.proj_outs = nn.ModuleList([nn.Linear(inner_dim, inner_dim) for _ in range(num_layers)])
        for proj in self.proj_outs:
            nn.init.zeros_(proj.weight)
            nn.init.zeros_(proj.bias)
        self.gradient_checkpointing = False

    @classmethod
    def from_transformer(cls, transformer, num_layers: int, stride: int = 1, spatial_factor: int = 8,
                         temporal_factor: int = 4, encoder_hidden_dim: int = 64, encoder_res_blocks: int = 2,
                         position_center=(0.0, 0.0, 1.0), depth_scale: float = 1.0,
                         displacement_scale: float = 50.0, load_weights: bool = True) -> ContactFlowControlNet:
        """A branch whose embedders and first ``num_layers`` blocks are copies of ``transformer``'s.

        Works on the meta device (then nothing is copied: shapes only, for parameter counts).
        """
        cfg = {k: transformer.config[k] for k in _COPIED if k in transformer.config}
        branch = cls(num_layers=num_layers, stride=stride, backbone_layers=transformer.config.num_layers,
                     spatial_factor=spatial_factor, temporal_factor=temporal_factor,
                     encoder_hidden_dim=encoder_hidden_dim, encoder_res_blocks=encoder_res_blocks,
                     position_center=tuple(position_center), depth_scale=depth_scale,
                     displacement_scale=displacement_scale, **cfg)
        if load_weights and not any(p.is_meta for p in transformer.parameters()):
            branch.patch_embedding.load_state_dict(transformer.patch_embedding.state_dict())
            branch.condition_embedder.load_state_dict(transformer.condition_embedder.state_dict())
            for i in range(num_layers):
                branch.blocks[i].load_state_dict(transformer.blocks[i].state_dict())
            if transformer.dtype != branch.dtype:
                branch.to(dtype=transformer.dtype)
        return branch

    def forward(
        self,
        hidden_states: torch.Tensor,
        timestep: torch.Tensor,
        encoder_hidden_states: torch.Tensor,
        control: torch.Tensor,
        encoder_hidden_states_image: torch.Tensor | None = None,
        conditioning_scale: float = 1.0,
    ) -> list[torch.Tensor]:
        """Residuals for the backbone.

        Args:
            hidden_states: (B, C_in, T', H', W') the same input the backbone gets.
            timestep: (B,) or (B, L) timesteps in [0, 1000].
            encoder_hidden_states: (B, L_text, text_dim) raw text-encoder states.
            control: (B, 7, T, H, W) rasterized contact flow at pixel resolution.
            conditioning_scale: multiplies every residual (0 switches the control off).

        Returns:
            ``num_layers`` tensors (B, L, D).
        """
        tokens, rotary_emb, _, timestep_proj, text = embed_inputs(
            self, hidden_states, timestep, encoder_hidden_states, encoder_hidden_states_image)
        control_tokens = self.control_encoder(control)
        if control_tokens.shape[1] != tokens.shape[1]:
            raise ValidationError("control", f"a control video giving {tokens.shape[1]} tokens (the clip's grid)",
                                  f"{control_tokens.shape[1]} tokens from shape {tuple(control.shape)}")
        tokens = tokens + control_tokens.to(tokens.dtype)
        residuals = []
        for block, proj in zip(self.blocks, self.proj_outs):
            tokens = run_block(self, block, tokens, text, timestep_proj, rotary_emb)
            residuals.append(proj(tokens) * conditioning_scale)
        return residuals
