"""Plant models, registered by name: `quarter`, `full`, `bench` (one module each).

A model is the physics only: it advances its state by one sample given the post setpoints
and the dampers' Coulomb force magnitudes, and reports the true values of the signals of one
DAQ sample. The nodes (driver, shaker), coil lag, noise and the bus are `rig.plant.sim` and
`rig.plant.node`.
"""
from __future__ import annotations

from collections.abc import Callable

from rig.plant.models.base import PlantModel
from rig.plant.settings import MODEL_REGISTRY, PlantSettings

REGISTRY = MODEL_REGISTRY


def make_model(settings: PlantSettings) -> PlantModel:
    """Build the model named by `settings.model`."""
    import importlib

    module, cls = REGISTRY[settings.model].split(":")
    factory: Callable[[PlantSettings], PlantModel] = getattr(importlib.import_module(module), cls)
    return factory(settings)


__all__ = ["REGISTRY", "PlantModel", "make_model"]
