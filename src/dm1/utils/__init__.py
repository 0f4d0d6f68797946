"""Helpers the packages share: atomic file writes (:mod:`~dm1.utils.atomic`), content digests of tensor
structures (:mod:`~dm1.utils.digest`), the demonstration / evaluation seed boundary
(:mod:`~dm1.utils.seeds`) and the ``torch.distributed`` context (:mod:`~dm1.utils.distributed`)."""
