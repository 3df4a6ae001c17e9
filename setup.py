"""Builds the native simulator kernel (quad2d_env/_sim.c); all metadata is in pyproject.toml."""

import os
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

# An install from source (pip install ., -e .) compiles the kernel on the machine that runs
# it, so it may use that CPU's vector units. A wheel may be copied to another machine, so it
# gets generic x86-64 / aarch64 code: an instruction the other CPU lacks would crash it.
# QUAD2D_PORTABLE=1 forces the generic build; QUAD2D_NATIVE=1 a native wheel.
wheel = "bdist_wheel" in sys.argv
portable = bool(os.environ.get("QUAD2D_PORTABLE")) or (wheel and not os.environ.get("QUAD2D_NATIVE"))
arch = [] if portable else ["-march=native", "-mprefer-vector-width=512"]
# -ffast-math lets GCC call glibc's vectorised sin/cos (libmvec); without the two
# -fno-builtin flags it would fuse sin and cos into a sincos call that does not vectorise.
# The kernel checks finiteness on raw bits, so it does not rely on IEEE NaN semantics.
# -fopenmp-simd honours `omp simd` without linking libgomp: the kernel's threads are its own
# pool, so nothing here touches the OpenMP runtime torch uses.
flags = ["-O3", "-ffast-math", "-fno-builtin-sin", "-fno-builtin-cos", "-fopenmp-simd", "-pthread", "-std=c11", *arch]


class BuildKernel(build_ext):
    """Always compiles: a kernel left in build/ by the other (native or generic) mode must not be reused."""

    def finalize_options(self) -> None:
        super().finalize_options()
        self.force = True


setup(
    cmdclass={"build_ext": BuildKernel},
    ext_modules=[
        Extension(
            "quad2d_env._sim",
            sources=["quad2d_env/_sim.c"],
            extra_compile_args=flags,
            libraries=["m"],
            extra_link_args=["-pthread"],
        )
    ],
)
