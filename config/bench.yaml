# trainmouse on the bench rig: a recording made on the train (`trainmouse run --record DIR`)
# played through the same daemon, whose CAN frames go to a real onboard unit. Every key not
# given here takes the default of config/trainmouse.yaml (see there for what each one means).
#
#   trainmouse -c config/bench.yaml run                 # plays cameras.*.device at rate 1
#   trainmouse -c config/bench.yaml run --rate 0 -o bench.csv --can-log bench.log
#                                                       # as fast as it goes, deterministic
#
# The camera models below must be the calibration the recording was made with (the daemon
# compares them with the recording's calibration record and names every field that differs);
# `trainmouse convert REC SEQ` writes it out as SEQ/sequence.yaml and the config in force as
# SEQ/recorded-config.yaml.
cameras:
  track:
    driver: replay         # a recording directory (frames.tmrec) or a sequence directory
    device: /srv/bench/recordings/run-0001
    replay_rate: 1.0       # 1: the recorded timing (the onboard unit sees the train's rate)
    width: 1280
    height: 1024
    bit_depth: 10
    K: [1400, 0, 640, 0, 1400, 512, 0, 0, 1]
    distortion: [0, 0, 0, 0, 0]
    mount: {x_m: 0.0, y_m: 0.0, height_m: 2.6, pitch_rad: 0.35, roll_rad: 0.0, yaw_rad: 0.0}
  tags:
    driver: replay         # the same recording's tag-camera frames
    device: /srv/bench/recordings/run-0001
    rate_hz: 30.0
    width: 1280
    height: 1024
    bit_depth: 8
    K: [4500, 0, 640, 0, 4500, 512, 0, 0, 1]
    distortion: [0, 0, 0, 0, 0]
    mount: {x_m: 0.0, y_m: 0.3, height_m: 2.5, pitch_rad: -0.05, roll_rad: 0.0, yaw_rad: 0.08}

can:
  enabled: true            # the real onboard unit on the bench
  interface: can0
  dbc_file: config/trainmouse.dbc

realtime:
  lock_memory: true
