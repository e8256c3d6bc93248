"""Kernels below the paper's model: the backbone's convolution algorithms (`conv`, with their
autotuning cache), XLA's own (`xla_conv`) and oneDNN's through XLA's FFI (`onednn`).
"""
