"""Build hook for the two native modules: rigvbus's ring fast path (rig/bus/_ring.c) and the
one-corner car's substeps (rig/plant/_corner.c).

Everything else is in pyproject.toml. Both extensions are optional: where one does not
build, its Python code runs (rigvbus: the same ring and protocol, `bus.native` says so; the
car: the generated substep code, bit-identical results, `ScalarCornerCar.native` says so).
"""
from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "rig.bus._ring",
            ["rig/bus/_ring.c"],
            optional=True,
            extra_compile_args=["-O2", "-Wall", "-Wno-missing-field-initializers"],
        ),
        Extension(
            "rig.plant._corner",
            ["rig/plant/_corner.c"],
            optional=True,
            # no fused multiply-add: the C sums must round as the generated Python ones do
            extra_compile_args=["-O2", "-Wall", "-ffp-contract=off"],
        ),
    ]
)
