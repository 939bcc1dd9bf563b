#include <cstdio>
#include <nlohmann/json.hpp>

#include "commands.hpp"

namespace ct4d::pipeline {

int run_config_show(const Context& ctx) {
  std::fputs(ctx.settings.to_yaml().c_str(), stdout);
  return 0;
}

int run_devices(const Context& ctx) {
  const CudaInfo ci = cuda_info();
  nlohmann::json j;
  j["cuda_compiled"] = ci.compiled;
  j["cuda_available"] = ci.available;
  j["device_count"] = ci.device_count;
  j["name"] = ci.name;
  j["total_bytes"] = ci.total_bytes;
  j["reason"] = ci.reason;
  j["selected"] = to_string(ctx.device);
  j["cpu_threads"] = cpu_threads();
  std::printf("%s\n", j.dump(2).c_str());
  return 0;
}

}  // namespace ct4d::pipeline
