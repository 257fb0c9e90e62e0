# The integration VM's trigger run (tests/vm/e2e.sh): the hardware trigger needs a camera driver
# that takes it (V4L2 has no standard trigger control), so the daemon replays the rendered
# sequence (`run --replay`) while it pulses CAM_TRIGGER on the gpio-sim chip once per frame
# period; gpio_sim_watch counts the pulses on the pin.
cameras:
  track:
    driver: replay
    trigger: hardware
    width: 640
    height: 512
    bit_depth: 16
    K: [700, 0, 320, 0, 700, 256, 0, 0, 1]
    distortion: [0, 0, 0, 0, 0]
    mount: {x_m: 0, y_m: 0, height_m: 2.6, pitch_rad: 0.35, roll_rad: 0, yaw_rad: 0}
gpio:
  enabled: true
  chip: trainmouse-sim
  trigger_line: CAM_TRIGGER
  trigger_pulse_us: 10000.0 # the longest allowed, so that gpio_sim_watch's sysfs polling sees most
sfm:
  binning: 1                 # the half-resolution geometry: already the SfM's working size
