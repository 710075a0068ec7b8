"""dexsafe's YAML presets (`dexsafe config --list`).

A package only so that the presets ship as package data: `service.config` finds them with importlib.resources
in an editable install, a wheel or an sdist alike, from any working directory.
"""
