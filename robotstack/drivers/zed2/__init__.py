"""Stereolabs ZED2 over UVC: discovery, capture, calibration, rectification, the live source;
its sensors over HID.

- ``modes``, ``discovery``, ``capture`` (V4L2 open and the newest-frame loop), ``decode``
  (YUYV to gray), ``pipeline`` (decode, split, rectify), ``live`` (the camera as a source),
  ``record`` (the camera's raw frames to a side-by-side video);
- ``zed_conf``, ``camera_yaml``, ``calibration`` (calibration files: ZED, YAML, KITTI
  ``calib.txt``), ``rectify``;
- ``sources`` (the ``zed2:`` opener), ``rowcheck`` (row error of matched features);
- the sensor MCU over HID: ``hid_discovery``, ``hidraw`` (plain-file hidraw access),
  ``sensor_report`` (report 0x01 in SI units), ``imu_stream`` (enable, keep alive, stamp),
  ``imu_csv``.

The stereo types are core's (:mod:`robotstack.stereo`); file sources are
:mod:`robotstack.datasets`'. See docs/zed2.md.
"""
