"""File sources that are not a device: KITTI-layout folders (``kitti``) and side-by-side videos
with a stamp sidecar (``video``). They import only core and OpenCV; a video's decoder (split and
rectify, with a calibration file) is handed in by whoever opens it."""
