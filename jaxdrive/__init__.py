"""jaxdrive: explainable end-to-end driving with learned visual attention, in JAX.

Cultrera et al., "Explaining Autonomous Driving by Learning End-to-End Visual
Attention", CVPR Workshops 2020. Importing it runs no computation; it only
sets XLA's CPU flags for JAX's backend to read when it starts (jaxdrive.runtime).
"""

from jaxdrive import runtime as _runtime

_runtime.configure_cpu()

__version__ = "0.1.0"
