"""Networks: time embeddings, condition encoders (low-dim MLP, ViT or CNN), the velocity nets (residual
MLP, temporal U-Net) and the policy.

Every embedding is a named submodule (``time_embed``, ``interval_embed``, ``cond_embed``) so that
:class:`~dm1.losses.Dispersion` can hook it.
"""

from dm1.nn.builder import PolicySpec, build_policy, build_velocity_net
from dm1.nn.conditioned import ConditionedNet
from dm1.nn.conv_encoder import ConvEncoder
from dm1.nn.embeddings import SinusoidalEmbedding, TimeEmbedding
from dm1.nn.image_encoder import ImageObsEncoder
from dm1.nn.mlp import ResidualMLP
from dm1.nn.net_config import VelocityNetConfig
from dm1.nn.obs_encoders import FlatObsEncoder, MLPObsEncoder
from dm1.nn.pixel_conv import PixelConv2d
from dm1.nn.policy import FlowPolicy
from dm1.nn.unet import ConditionalUnet1D
from dm1.nn.velocity import EMBEDDING_LAYERS, FlowVelocityNet
from dm1.nn.vit import RandomShift, ViTEncoder

__all__ = [
    "EMBEDDING_LAYERS",
    "ConditionalUnet1D",
    "ConditionedNet",
    "ConvEncoder",
    "FlatObsEncoder",
    "FlowPolicy",
    "FlowVelocityNet",
    "ImageObsEncoder",
    "MLPObsEncoder",
    "PixelConv2d",
    "PolicySpec",
    "RandomShift",
    "ResidualMLP",
    "SinusoidalEmbedding",
    "TimeEmbedding",
    "VelocityNetConfig",
    "ViTEncoder",
    "build_policy",
    "build_velocity_net",
]
