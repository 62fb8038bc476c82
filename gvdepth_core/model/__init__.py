"""GVDepth model: encoders, network and its configuration."""
from .encoders import BACKBONES, build_encoder
from .network import OUTPUT_NAMES, REPRESENTATIONS, GVDepthModel, ModelConfig, OnnxWrapper, build_model

__all__ = ["BACKBONES", "OUTPUT_NAMES", "REPRESENTATIONS", "GVDepthModel", "ModelConfig", "OnnxWrapper",
           "build_encoder", "build_model"]
