#include "pipeline/realtime.hpp"

#include <fmt/format.h>
#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>

#include <cerrno>
#include <cstring>

namespace trainmouse::pipeline {

std::string applyToCurrentThread(const ThreadSettings& settings) {
  std::string problems;
  const auto add = [&](const std::string& p) { problems += problems.empty() ? p : "; " + p; };
  if (settings.name[0] != '\0') pthread_setname_np(pthread_self(), settings.name);
  if (settings.cpu >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(static_cast<unsigned>(settings.cpu), &set);
    if (const int e = pthread_setaffinity_np(pthread_self(), sizeof set, &set); e != 0)
      add(fmt::format("CPU affinity {} of thread {}: {}", settings.cpu, settings.name,
                      systemErrorText(e)));
  }
  if (settings.priority > 0) {
    sched_param param{};
    param.sched_priority = settings.priority;
    if (const int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &param); e != 0)
      add(
          fmt::format("SCHED_FIFO priority {} of thread {}: {} (needs CAP_SYS_NICE or "
                      "LimitRTPRIO)",
                      settings.priority, settings.name, systemErrorText(e)));
  }
  return problems;
}

std::string lockProcessMemory() {
  if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
    return fmt::format("mlockall: {} (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)",
                       systemErrorText(errno));
  return {};
}

}  // namespace trainmouse::pipeline
