# trainmouse-recording/1: the recording format, its reader (outside input: validated, fuzzed),
# the real-time writer and the camera tap. Hardware-free, so it lives in src/.
find_package(ZLIB REQUIRED)
add_library(trainmouse_recording
  recording_format.cpp
  recording_reader.cpp
  recording_tap.cpp
  recording_writer.cpp
)
target_link_libraries(trainmouse_recording
  PUBLIC trainmouse_core
  PRIVATE ZLIB::ZLIB Threads::Threads)
