"""UDepth (Yu, Wu, Islam, ICRA 2023) rebuilt for offline ONNX export.

The module tree and parameter names follow the authors' published model so that their
checkpoints (``model_RMI.pth``, ``model_RGB.pth``) load with ``strict=True``; the code is
written from the architecture description, not copied. Nothing here downloads weights.
"""

from .model import UDepth, count_parameters, load_checkpoint, random_init

__all__ = ["UDepth", "count_parameters", "load_checkpoint", "random_init"]
