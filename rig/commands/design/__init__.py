"""`rig design` studies, one module each, discovered by rig.commands.design_cmd."""
