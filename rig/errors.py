"""One exception tree for the rig. The CLI turns any RigError into a one-line message and exit 1."""


class RigError(Exception):
    """Base of every error the rig raises on purpose."""


class ConfigError(RigError, ValueError):
    """A missing or wrong configuration value; the message names the key."""


class BusError(RigError):
    """The bus cannot be opened or was lost."""


class CodecError(RigError, ValueError):
    """A frame cannot be encoded or decoded."""


class ProfileError(RigError, ValueError):
    """A drive profile is malformed or breaks a post limit."""
