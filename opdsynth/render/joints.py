"""The joint limits SAPIEN loads against the manifest's, at an object's scale (objects and scenes alike)."""

from __future__ import annotations

from dataclasses import replace

from opdsynth.assets.manifest import ObjectRecord, PartRecord


def scaled_part(part: PartRecord, scale: float) -> PartRecord:
    """The part's record at an object's scale: prismatic limits and values scale (as SAPIEN loads them)."""
    if part.joint_type != "prismatic" or scale == 1.0:
        return part
    return replace(
        part,
        lower=part.lower * scale,
        upper=part.upper * scale,
        closed_value=part.closed_value * scale,
        open_value=part.open_value * scale,
    )


def check_limits(loaded: dict, obj: ObjectRecord, scale: float = 1.0) -> None:
    """The joint limits SAPIEN loaded (`loaded`: joint -> (lower, upper)) are the manifest's, at `scale`; a
    manifest made from other data raises, naming the object, the joint and both ranges."""
    where = f"object {obj.model_id}" + ("" if scale == 1.0 else f" at scale {scale:.4f}")
    for p in obj.parts:
        sp = scaled_part(p, scale)
        lo, hi = loaded.get(p.joint, (None, None))
        if lo is None or abs(lo - sp.lower) > 1e-4 or abs(hi - sp.upper) > 1e-4:
            raise ValueError(
                f"{where}, {p.joint}: SAPIEN loads limits ({lo}, {hi}), the manifest says "
                f"({sp.lower}, {sp.upper}): re-run relabel-parts on this data"
            )
