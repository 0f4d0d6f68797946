"""dm1: MeanFlow with dispersive regularization for one-step robot policies, as torchrl pieces.

Subpackages (import what you need; nothing heavy is imported here):

- :mod:`dm1.losses`: flow objectives (``MeanFlowLoss``, ``ShortCutLoss``, ``ReFlowLoss``) and
  dispersive regularizers (``InfoNCEL2``, ``InfoNCECosine``, ``Hinge``, ``Covariance``, ``Dispersion``).
- :mod:`dm1.samplers`: multi-step samplers (``MeanFlowSampler``, ``EulerSampler``, ``ShortCutSampler``).
- :mod:`dm1.nn`: embeddings, velocity trunks, ViT encoder and the ``FlowPolicy`` actor.
- :mod:`dm1.normalize`: min-max normalisation of TensorDict entries to [-1, 1].

See ``docs/conventions.md`` for the time convention, shapes and key names.
"""

__version__ = "0.1.0"
