"""The CAN wire format: the DBC codec, E2E protection (CRC + counter), bus load."""
