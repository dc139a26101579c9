"""The compiled part of the package (everything else is in pyproject.toml).

sitl/_flight.c is the batch of physics steps and controller updates a vehicle runs
(sitl/simulation.py falls back to the Python modules it repeats when it is not built). Built
without fused multiply-add, so its results equal the Python path's to the last bit.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "sitl._flight",
            sources=["sitl/_flight.c"],
            extra_compile_args=["-O2", "-ffp-contract=off"],
        )
    ]
)
