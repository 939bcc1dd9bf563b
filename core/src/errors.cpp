#include "ct4d/core/errors.hpp"

namespace ct4d {

InputError::InputError(std::string file, std::string field, std::string value, std::string reason)
    : Error(file + ": field " + field + " = " + value + ": " + reason),
      file_(std::move(file)),
      field_(std::move(field)),
      value_(std::move(value)),
      reason_(std::move(reason)) {}

ConfigError::ConfigError(std::string key, std::string value, std::string reason)
    : Error("config: " + key + " = " + value + ": " + reason),
      key_(std::move(key)),
      value_(std::move(value)),
      reason_(std::move(reason)) {}

OutputError::OutputError(std::string path, std::string reason)
    : Error(path + ": cannot write: " + reason), path_(std::move(path)) {}

DeviceOutOfMemory::DeviceOutOfMemory(std::string what_for, std::uint64_t requested_bytes,
                                     std::uint64_t free_bytes)
    : DeviceError("GPU out of memory for " + what_for + ": asked " + std::to_string(requested_bytes) +
                  " bytes, " + std::to_string(free_bytes) + " free"),
      requested_(requested_bytes),
      free_(free_bytes) {}

}  // namespace ct4d
