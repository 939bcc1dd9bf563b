#pragma once
/// @file errors.hpp
/// Typed errors shared by every stage. Library code throws these; it never aborts,
/// exits or prints.

#include <cstdint>
#include <stdexcept>
#include <string>

namespace ct4d {

/// Base of every ct4d error.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what) : std::runtime_error(what) {}
};

/// Bad input data: names the file, the field and the offending value.
/// what() reads "FILE: field FIELD = VALUE: REASON".
class InputError : public Error {
 public:
  InputError(std::string file, std::string field, std::string value, std::string reason);
  const std::string& file() const { return file_; }
  const std::string& field() const { return field_; }
  const std::string& value() const { return value_; }
  const std::string& reason() const { return reason_; }

 private:
  std::string file_, field_, value_, reason_;
};

/// Bad configuration: names the key, the value and what was expected.
class ConfigError : public Error {
 public:
  ConfigError(std::string key, std::string value, std::string reason);
  const std::string& key() const { return key_; }

 private:
  std::string key_, value_, reason_;
};

/// A failure of the compute device (driver missing, launch failure).
class DeviceError : public Error {
 public:
  explicit DeviceError(const std::string& what) : Error(what) {}
};

/// The GPU could not allocate what was asked. Recoverable: split the work or fall
/// back to the CPU.
class DeviceOutOfMemory : public DeviceError {
 public:
  DeviceOutOfMemory(std::string what_for, std::uint64_t requested_bytes, std::uint64_t free_bytes);
  std::uint64_t requested_bytes() const { return requested_; }
  std::uint64_t free_bytes() const { return free_; }

 private:
  std::uint64_t requested_, free_;
};

/// An output could not be written completely (disk full, permission, I/O error): names
/// the path and the system's reason. Nothing is left under the final name.
class OutputError : public Error {
 public:
  OutputError(std::string path, std::string reason);
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

/// Arguments that violate a function's contract (sizes that do not match, etc.).
class InvalidArgument : public Error {
 public:
  explicit InvalidArgument(const std::string& what) : Error(what) {}
};

}  // namespace ct4d
