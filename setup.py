"""Build hook for the one native module: rigvbus's ring fast path (rig/bus/_ring.c).

Everything else is in pyproject.toml. The extension is optional: where it does not build,
rigvbus runs its pure-Python path (same ring, same protocol) and `bus.native` says so.
"""
from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "rig.bus._ring",
            ["rig/bus/_ring.c"],
            optional=True,
            extra_compile_args=["-O2", "-Wall", "-Wno-missing-field-initializers"],
        )
    ]
)
