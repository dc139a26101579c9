"""The compiled part of the package (everything else is in pyproject.toml).

sitl/_flight.c is the batch of physics steps and controller updates a vehicle runs. Built
without fused multiply-add, so its results equal the Python path's to the last bit. Optional:
on a machine without a C compiler and Python's headers the install goes on without it and
sitl/simulation.py flies the Python modules it repeats (about 3x slower; .ci/run checks that
it was built).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "sitl._flight",
            sources=["sitl/_flight.c"],
            extra_compile_args=["-O2", "-ffp-contract=off"],
            optional=True,
        )
    ]
)
