# The small track camera of small-camera.yaml plus a tag camera at half the default resolution
# (same field of view), for fast command-line tests of the tag fixes.
cameras:
  track:
    driver: sim
    width: 640
    height: 512
    bit_depth: 10
    K: [700, 0, 320, 0, 700, 256, 0, 0, 1]
    distortion: [0, 0, 0, 0, 0]
    mount: {x_m: 0, y_m: 0, height_m: 2.6, pitch_rad: 0.35, roll_rad: 0, yaw_rad: 0}
  tags:
    driver: replay
    rate_hz: 30.0
    exposure_us: 200.0
    width: 640
    height: 512
    bit_depth: 8
    K: [2250, 0, 320, 0, 2250, 256, 0, 0, 1]
    distortion: [0, 0, 0, 0, 0]
    mount: {x_m: 0, y_m: 0.3, height_m: 2.5, pitch_rad: -0.05, roll_rad: 0, yaw_rad: 0.08}
tags:
  decimate: 1.0
  map_sigma_m: 0.0
sfm:
  binning: 1                 # already the size the SfM's parameters are set for
