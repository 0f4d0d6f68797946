"""Multi-step samplers from noise (t = 1) to action chunks (t = 0); TensorDict in, TensorDict out."""

from dm1.samplers.flow_samplers import SAMPLERS, EulerSampler, FlowSampler, MeanFlowSampler, ShortCutSampler

__all__ = ["SAMPLERS", "EulerSampler", "FlowSampler", "MeanFlowSampler", "ShortCutSampler"]
