"""Pure math: models, estimators, control laws, design and analysis. No I/O, no CAN, never imports rig."""
