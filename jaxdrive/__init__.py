"""jaxdrive: explainable end-to-end driving with learned visual attention, in JAX.

Cultrera et al., "Explaining Autonomous Driving by Learning End-to-End Visual
Attention", CVPR Workshops 2020. Nothing runs on import.
"""

__version__ = "0.1.0"
