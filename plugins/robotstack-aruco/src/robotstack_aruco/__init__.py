"""robotstack-aruco: a localizer that estimates map→base_link from ArUco fiducial markers.

It depends only on robotstack's public API (the localizer contract, the hook marker, the pose and
stereo frame types) and shows how a third-party sensor joins the pose layer the selector uses.
"""

__version__ = "0.1.0"
