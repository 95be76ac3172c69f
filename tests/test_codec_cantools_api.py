"""The codec's fast path reads cantools' private ``Message._codecs``: the version is pinned, and
a cantools that changes it fails with a message that says what to do, not an AttributeError."""
from __future__ import annotations

import cantools
import pytest

from rig import DBC_PATH
from rig.errors import CodecError
from rig.wire.codec import CANTOOLS_CHECKED, Codec, compiled_formats


def test_installed_cantools_is_a_checked_version():
    assert cantools.__version__.split(".")[0] == CANTOOLS_CHECKED, (
        f"cantools {cantools.__version__} is installed; rig/wire/codec.py's fast path was checked on "
        f"{CANTOOLS_CHECKED}.x: re-check Message._codecs and update CANTOOLS_CHECKED and the pin")


def test_changed_private_api_is_a_clear_error(monkeypatch):
    db = cantools.database.load_file(str(DBC_PATH))
    message = db.get_message_by_name("RIG_HEARTBEAT")
    monkeypatch.setattr(message, "_codecs", {"signals": []}, raising=False)
    with pytest.raises(CodecError, match=r"changed Message._codecs .*install cantools 45\.x"):
        compiled_formats(message)


def test_codec_builds_on_the_installed_cantools():
    codec = Codec(DBC_PATH)
    msg = codec.encode("RIG_HEARTBEAT", {"MODE": 1})
    assert codec.decode(msg).values["MODE"] == 1
