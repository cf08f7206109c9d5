"""Stereolabs ZED2 over UVC: discovery, capture, calibration, rectification, stereo sources.

- ``frames``: the shared ``StereoCalibration`` / ``StereoFrame`` / ``StereoSource`` types;
- ``modes``, ``discovery``, ``capture`` (V4L2 open and the newest-frame loop), ``decode``
  (YUYV to gray), ``pipeline`` (decode, split, rectify), ``live`` (the camera as a source);
- ``zed_conf``, ``camera_yaml``, ``kitti``, ``calibration`` (calibration files), ``rectify``;
- ``recording`` (side-by-side videos with a stamp sidecar), ``sources`` (the source-spec
  openers), ``rowcheck`` (row error of matched features).

See docs/zed2.md.
"""
