"""Constants the plant needs beyond `controllers.params` (data only; Table 4.12's car is
`controllers.params.FullCarParams`)."""
from __future__ import annotations

GRAVITY = 9.81  # m/s^2
