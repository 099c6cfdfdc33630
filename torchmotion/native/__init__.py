"""Native CPU kernels (numba ``@njit``) for the no-grad step of one or a few streams (issue 20).

Optional: ``pip install torchmotion[fast]`` installs numba (pip wheels, no compiler). The predictor uses them by
itself where they apply (:mod:`torchmotion.native.dispatch` decides, in one place); the torch path stays the
reference for gradients, training, large batches and GPUs. ``settings.native_step`` (or the environment's
``TORCHMOTION_NATIVE=0``) turns them off.

Modules, one idea each: :mod:`.belief` (the phase belief's update, moments, evidence, prefix), :mod:`.conditioning`
(the tables' ``H(s), b(s)`` and one Kalman update), :mod:`.motion` (the whole in-motion step of a few streams),
:mod:`.dispatch` (when, and the tensors' glue).
"""

from torchmotion.native.dispatch import MAX_STREAMS, available, native_applies, native_step

__all__ = ["MAX_STREAMS", "available", "native_applies", "native_step"]
