"""Builds the native simulator kernel (quad2d_env/_sim.c); all metadata is in pyproject.toml."""

import os

from setuptools import Extension, setup

# The kernel is compiled on the machine that runs it (pip builds it at install time),
# so it may use that CPU's vector units; QUAD2D_PORTABLE=1 builds a generic binary.
arch = [] if os.environ.get("QUAD2D_PORTABLE") else ["-march=native", "-mprefer-vector-width=512"]
# -ffast-math lets GCC call glibc's vectorised sin/cos (libmvec); without the two
# -fno-builtin flags it would fuse sin and cos into a sincos call that does not vectorise.
# The kernel checks finiteness on raw bits, so it does not rely on IEEE NaN semantics.
# -fopenmp-simd honours `omp simd` without linking libgomp: the kernel's threads are its own
# pool, so nothing here touches the OpenMP runtime torch uses.
flags = ["-O3", "-ffast-math", "-fno-builtin-sin", "-fno-builtin-cos", "-fopenmp-simd", "-pthread", "-std=c11", *arch]

setup(
    ext_modules=[
        Extension(
            "quad2d_env._sim",
            sources=["quad2d_env/_sim.c"],
            extra_compile_args=flags,
            libraries=["m"],
            extra_link_args=["-pthread"],
        )
    ]
)
