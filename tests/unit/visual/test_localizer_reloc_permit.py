"""The visual localizer's relocalization permit (``reloc_permit``): a refused try is LOST with
the reason, is not counted as a try (the map asks again on the next frame), and never yields a
pose; a granted one relocalizes as before."""

from __future__ import annotations

from posed_scene import MOUNT, base_pose, corridor_map, observe

from robotstack.localizers.visual.localizer import (
    STEREO_FEATURES,
    LocalizerConfig,
    VisualLocalizer,
)


def test_a_refused_permit_defers_the_relocalization_and_a_granted_one_relocalizes() -> None:
    visual_map, xyz, desc = corridor_map(seed=1)
    loc = VisualLocalizer(visual_map, name="m", config=LocalizerConfig(reloc_interval_s=0.3))
    asked: list[int] = []
    allow = {"now": False}

    def permit(stamp_ns: int) -> bool:
        asked.append(stamp_ns)
        return allow["now"]

    loc.reloc_permit = permit

    def update(i: int, x: float):  # type: ignore[no-untyped-def]
        feats = observe(xyz, desc, base_pose(x, 0.0, 0.0) @ MOUNT, seed=500 + i, stamp_ns=i * 10**8)
        return loc.update(feats.stamp_ns, {STEREO_FEATURES: feats})

    unbudgeted = VisualLocalizer(visual_map, name="u")
    feats = observe(xyz, desc, base_pose(2.0, 0.0, 0.0) @ MOUNT, seed=500, stamp_ns=0)
    assert unbudgeted.update(0, {STEREO_FEATURES: feats}).ok  # the same frame, no permit asked
    refused = [update(i, 2.0 + 0.05 * i) for i in range(3)]  # in the map, but never allowed
    assert all(not e.ok and e.pose is None for e in refused)
    assert all("relocalization deferred" in (e.error or "") for e in refused)
    assert asked == [0, 10**8, 2 * 10**8]  # a deferral is no try: asked again on every frame
    allow["now"] = True
    assert update(3, 2.15).ok  # granted: relocalized at once
    assert update(4, 2.2).ok and len(asked) == 4  # tracking asks nothing
