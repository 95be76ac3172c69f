"""Whether to use one of the optional C extensions (``rig.bus._ring``, ``rig.plant._corner``;
built by setup.py where a compiler is present)."""
from __future__ import annotations

import os
from types import ModuleType


def native_wanted(native: bool | str | None, env_var: str, module: ModuleType | None) -> bool:
    """``native`` if given, else the environment variable ``env_var`` (unset: yes); strings
    (python-can passes config values as strings) "0", "false", "no", "off" and "" mean no.
    Never when ``module``, the extension, is None (not built)."""
    if native is None:
        native = os.environ.get(env_var, "1")
    if isinstance(native, str):
        native = native.strip().lower() not in ("0", "false", "no", "off", "")
    return bool(native) and module is not None
