"""Controllers that fly ``Quad2DTarget-v0``: each maps the observation to the two throttles.

* :mod:`policies.base`: :class:`Policy` (``act``, ``reset``, ``name``) and :class:`SB3Policy`.
* :mod:`policies.gcnet`: the G&CNet flown in NumPy (:class:`GCNetPolicy`); torch is not needed.
* :mod:`policies.gcnet_torch`: the G&CNet as a torch module, for training.
* :mod:`policies.diffgc`: DiffG&C, the minimum-snap plus differential-flatness baseline.
* :mod:`policies.cascaded_pd`: a cascaded PD hover controller.
* :mod:`policies.imitation_policy`: MLP policies trained with ``imitation`` (BC, DAgger).
* :mod:`policies.rl_runs`: the SB3 runs of ``python -m train.rl``.
* :mod:`policies.export`: a G&CNet as plain C99 or ONNX.
* :mod:`policies.model_files`: the safetensors + JSON model files and their checks.
"""

from .base import Policy, SB3Policy
from .gcnet import GCNetPolicy

__all__ = ["Policy", "SB3Policy", "GCNetPolicy"]
