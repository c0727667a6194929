"""opdsynth: synthetic data of openable parts, after OPDSynth (Jiang et al., ECCV 2022).

`import opdsynth` works without SAPIEN or torch; the renderer and the model are imported when asked for.
"""

__version__ = "0.1.0"
