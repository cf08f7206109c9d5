"""Entry point module (group ``robotstack``, name ``aruco``): registers the ``aruco`` localizer."""

from __future__ import annotations

from robotstack import hookimpl
from robotstack.localizer_contract import STEREO_FRAME, LocalizerKind, RegisterLocalizer
from robotstack_aruco import __version__
from robotstack_aruco.localizer import ArucoLocalizer

__all__ = ["__version__", "robotstack_register_localizers"]


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """Register the fiducial-marker localizer (a map localizer fed by raw stereo frames)."""
    register(
        "aruco",
        ArucoLocalizer,
        kind=LocalizerKind.MAP,
        inputs=(STEREO_FRAME,),
        description="map→base_link from ArUco markers listed in a marker map file",
    )
