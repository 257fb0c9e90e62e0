# The default geometry at half resolution (same field of view), for fast command-line tests.
cameras:
  track:
    driver: sim
    width: 640
    height: 512
    bit_depth: 10
    K: [700, 0, 320, 0, 700, 256, 0, 0, 1]
    distortion: [0, 0, 0, 0, 0]
    mount: {x_m: 0, y_m: 0, height_m: 2.6, pitch_rad: 0.35, roll_rad: 0, yaw_rad: 0}
# Already the size the SfM's parameters are set for (sfm.binning 2 of the full camera).
sfm:
  binning: 1
