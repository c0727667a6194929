"""Stage 1, assets: object folders in, a Manifest out.

Takes PartNet-Mobility folders (`partnet.py` reads one: URDF, meshes, semantics, mobility_v2.json) or makes
objects of opdsynth's own in the same format (`procedural/`). `relabel.py` maps raw part labels to
drawer/door/lid by category, finds each part's closed state, holds every other moving link, and splits by
object; `manifest.py` is the typed Manifest/ObjectRecord it gives; `coverage.py` counts what was kept and why
the rest was dropped. Imports no other stage.
"""
