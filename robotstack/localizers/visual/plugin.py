"""The built-in ``visual-sparse-map`` plugin: the shared front end and one localizer per map.

- Derived input ``stereo_features`` (requires ``stereo_frame``): the ORB front end, run once per
  frame and shared by every map's localizer. Its settings come from the run's resource
  ``"visual_frontend"``: a :class:`FrontEndConfig` or a table of its fields (defaults otherwise).
- Localizer ``visual-sparse-map`` (kind MAP, input ``stereo_features``)::

      [[localizer]]
      plugin = "visual-sparse-map"
      name = "map1"
      map = "maps/cond1.map"     # required, relative to the config file
      frame = "map"              # optional parent frame of the estimates (default: the name)
      min_inliers = 30           # optional LocalizerConfig fields

  The camera mount is the run's resource ``"camera_mount"`` (4x4 ``T_base_cam``) when given,
  otherwise the mount stored in the map.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import numpy as np

from robotstack import hookimpl
from robotstack.errors import ConfigError, InputError
from robotstack.localizer_contract import (
    STEREO_FRAME,
    InputDeriver,
    Localizer,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterInput,
    RegisterLocalizer,
)
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.localizer import (
    STEREO_FEATURES,
    LocalizerConfig,
    VisualLocalizer,
)
from robotstack.localizers.visual.mapfile import load_map, spec_map_path
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.stereo import StereoFrame

PLUGIN_NAME = "visual-sparse-map"
_OWN_OPTIONS = ("map", "frame")


def frontend_config(value: object) -> FrontEndConfig:
    """The front-end settings of a ``"visual_frontend"`` resource (config, table or ``None``)."""
    if value is None:
        return FrontEndConfig()
    if isinstance(value, FrontEndConfig):
        return value
    if isinstance(value, Mapping):
        known = {f.name for f in fields(FrontEndConfig)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ConfigError(
                f"unknown front-end option (known: {', '.join(sorted(known))})",
                source="visual_frontend",
                field=unknown[0],
            )
        return FrontEndConfig(**dict(value))
    raise ConfigError(
        f"expected a FrontEndConfig or a table, got {type(value).__name__}",
        source="visual_frontend",
    )


def make_feature_deriver(context: LocalizerContext) -> InputDeriver:
    """The ``stereo_features`` deriver: one front end for the run, features once per frame."""
    front_end = FrontEnd(frontend_config(context.resources.get("visual_frontend")))

    def derive(inputs: Mapping[str, object]) -> StereoFeatures:
        frame = inputs.get(STEREO_FRAME)
        if not isinstance(frame, StereoFrame):
            raise InputError(
                f"expected a StereoFrame, got {type(frame).__name__}", field=STEREO_FRAME
            )
        return front_end.extract(frame)

    return derive


def create_visual_localizer(spec: LocalizerSpec, context: LocalizerContext) -> Localizer:
    """Factory of the ``visual-sparse-map`` localizer: loads the map named by option ``map``."""
    path = spec_map_path(spec)
    frame = spec.options.get("frame", spec.name)
    if not isinstance(frame, str) or not frame:
        raise ConfigError("must be a non-empty frame name", source=spec.source, field="frame")
    tuning: dict[str, Any] = {k: v for k, v in spec.options.items() if k not in _OWN_OPTIONS}
    config = LocalizerConfig.from_options(tuning, source=spec.source)
    visual_map = load_map(path)
    mount = context.resources.get("camera_mount")
    T_base_cam = None
    if mount is not None:
        T_base_cam = np.asarray(mount, dtype=np.float64)
        if T_base_cam.shape != (4, 4) or not np.all(np.isfinite(T_base_cam)):
            raise ConfigError("expected a finite 4x4 T_base_cam", field="camera_mount")
    return VisualLocalizer(
        visual_map, name=spec.name, frame=frame, config=config, camera_mount=T_base_cam
    )


@hookimpl
def robotstack_register_inputs(register: RegisterInput) -> None:
    """Register ``stereo_features``: ORB features of each stereo frame, shared by all maps."""
    register(
        STEREO_FEATURES,
        description="ORB features with stereo depth of each rectified frame (StereoFeatures)",
        requires=(STEREO_FRAME,),
        factory=make_feature_deriver,
    )


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """Register the built-in ``visual-sparse-map`` localizer."""
    register(
        PLUGIN_NAME,
        create_visual_localizer,
        kind=LocalizerKind.MAP,
        inputs=(STEREO_FEATURES,),
        description="localization-only tracking in a visual sparse map (ORB keyframes, points)",
    )
