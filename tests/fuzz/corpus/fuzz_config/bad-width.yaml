cameras:
  track:
    width: -3
