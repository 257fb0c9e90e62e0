#pragma once
// GigE Vision and USB3 Vision cameras through Aravis 0.8: the product's CameraSource
// (src/core/camera_source.hpp).
//
// Behaviour, in one place
// - create() checks what it can without a camera (pixel format, trigger, sizes); start() opens
//   the device (an Aravis device id or an IP address; empty: the first camera found) and sets,
//   in this order, pixel format, region (exactly model.width x model.height, centred on the
//   sensor), frame rate, exposure and gain (automatic modes off), trigger, and for GigE Vision
//   the packet size and packet resend, then streams into `buffers` preallocated buffers.
//   Values are checked against the camera's bounds first and read back after (Aravis would
//   clamp or ignore them silently). A feature the camera lacks is an error when the config asks
//   for something other than its default, a warning otherwise.
// - grab() hands over only complete frames of the expected payload type, size and format.
//   Damaged buffers (missing packets, size mismatch, unpack failure, repeated frame ids) are
//   counted in `incomplete` and go back to the stream; the wait goes on for the rest of the
//   timeout. Gaps in the camera's frame ids (16-bit GigE Vision 1 block ids unwrapped, 0
//   skipped) are counted in `dropped`.
// - capture_ns is mid-exposure on CLOCK_MONOTONIC: the device time stamp mapped to the host
//   clock through the lower envelope of (arrival of the frame's leader - device time stamp),
//   which puts it at the end of the exposure plus the shortest network delay (a camera sends
//   the leader once the exposure is over), minus half the exposure. Without a device time
//   stamp the leader's arrival itself is used. Aravis stamps the leader's arrival with
//   g_get_real_time(), CLOCK_REALTIME in microseconds; it is moved to CLOCK_MONOTONIC with the
//   clocks' difference read at the hand-over.
// - The camera vanishing (Aravis's "control-lost", raised by the GigE Vision heartbeat after
//   about 6 s of silence on loopback) makes grab() return lost; until then grab() returns
//   timeout. stop() after that takes about 5 s more inside Aravis (measured on loopback:
//   releasing the stream and the device waits for GVCP requests to the dead camera to time
//   out; the ArvGvDevice of 0.8.26 has no property for its GVCP timeout or retries).
// - No heap allocation in grab() apart from what glib's queues do inside Aravis (a list node
//   per buffer pushed).
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "camera/aravis/frame_timing.hpp"
#include "core/camera_source.hpp"
#include "core/config.hpp"
#include "core/error.hpp"
#include "core/pixel_format.hpp"

// The same types as Aravis's own typedefs (G_DECLARE_*_TYPE): users of this header need no glib.
// The tags are Aravis's, so they must be spelt as it spells them.
// NOLINTNEXTLINE(bugprone-reserved-identifier): Aravis's own struct tag, not a name of ours
using ArvCamera = struct _ArvCamera;
// NOLINTNEXTLINE(bugprone-reserved-identifier): Aravis's own struct tag, not a name of ours
using ArvStream = struct _ArvStream;

namespace trainmouse {

// The GenICam PixelFormat entry of a format; empty for y10p, which GenICam cameras do not send.
std::string_view genicamPixelFormatName(PixelFormat format);

// What the Aravis stream reports besides the counters (for logs and tests).
struct AravisStreamStatistics {
  std::uint64_t completed_buffers = 0;
  std::uint64_t failed_buffers = 0;
  std::uint64_t underruns = 0;        // frames lost because no buffer was free
  std::uint64_t resent_packets = 0;   // GigE Vision: packets asked for again and received
  std::uint64_t missing_packets = 0;  // GigE Vision: packets that never arrived
};

// The settings start() applied, as read back from the camera.
struct AravisAppliedSettings {
  std::string device_id;  // as Aravis reports it (vendor's DeviceID)
  std::string model;      // vendor and model name
  int width = 0;
  int height = 0;
  int offset_x = 0;
  int offset_y = 0;
  double frame_rate_hz = 0.0;  // 0: not set (hardware trigger, or no such feature)
  double exposure_us = 0.0;
  double gain_db = 0.0;
  bool gige = false;
  unsigned packet_size = 0;  // GigE Vision only
  bool packet_resend = false;
  std::size_t payload_bytes = 0;
};

class AravisCamera final : public CameraSource {
 public:
  // role: the config section, "cameras.track" or "cameras.tags", for every message.
  static Expected<std::unique_ptr<AravisCamera>> create(const CameraConfig& config,
                                                        std::string role);
  ~AravisCamera() override;
  AravisCamera(const AravisCamera&) = delete;
  AravisCamera& operator=(const AravisCamera&) = delete;

  const std::string& name() const override { return name_; }
  Expected<void> start() override;
  void stop() noexcept override;
  GrabResult grab(CameraFrame& into, std::int64_t timeout_ns) override;
  const CameraCounters& counters() const override { return counters_; }
  const std::string& lastError() const override { return last_error_; }

  AravisStreamStatistics streamStatistics() const;
  const AravisAppliedSettings& applied() const { return applied_; }
  PixelFormat pixelFormat() const { return format_; }

  // The Aravis handles deleted with g_object_unref.
  struct ObjectUnref {
    void operator()(void* object) const noexcept;
  };

 private:
  AravisCamera(const CameraConfig& config, std::string role, PixelFormat format);
  Expected<void> open();
  Expected<void> configurePixelFormat();
  Expected<void> configureRegion();
  Expected<void> configureFrameRate();
  Expected<void> configureExposureAndGain();
  Expected<void> configureTrigger();
  Expected<void> configureTransport();
  Expected<void> startStream();
  void release() noexcept;
  std::string failure(std::string_view what) const;  // prefixed with role and device
  static void onControlLost(void* device, void* self);
  void countIncomplete();

  CameraConfig config_;
  std::string role_;
  std::string name_;
  PixelFormat format_;
  std::uint32_t wire_format_;  // the PFNC code buffers must carry
  std::size_t line_bytes_;     // one unpadded line on the wire

  std::unique_ptr<ArvCamera, ObjectUnref> camera_;
  std::unique_ptr<ArvStream, ObjectUnref> stream_;
  unsigned long control_lost_handler_ = 0;
  std::atomic<bool> control_lost_{false};
  bool lost_reported_ = false;  // grab() said lost; the next good start() is a reconnect
  bool started_once_ = false;

  AravisAppliedSettings applied_;
  FrameIdUnwrapper frame_ids_;
  DeviceClockMapper device_clock_;
  std::uint64_t incomplete_since_frame_ = 0;
  CameraCounters counters_;
  std::string last_error_;
};

}  // namespace trainmouse
