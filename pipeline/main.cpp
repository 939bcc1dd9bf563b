// ct4d entry point: maps ct4d errors to messages and exit codes. The service never
// sees an abort from here: every error is a message and a code (2 configuration and
// usage, 3 input data, 4 compute device, 1 anything else).
#include <cstdio>
#include <exception>
#include <string>

#include "cli.hpp"
#include "ct4d/core/errors.hpp"
#include "log.hpp"

int main(int argc, char** argv) {
  using namespace ct4d;
  auto fail = [](const std::string& kind, const std::exception& e, int code) {
    pipeline::log_error(kind + ": " + e.what());
    return code;
  };
  try {
    return pipeline::run_cli(argc, argv);
  } catch (const ConfigError& e) {
    return fail("configuration error", e, 2);
  } catch (const InputError& e) {
    return fail("input error", e, 3);
  } catch (const DeviceError& e) {
    return fail("device error", e, 4);
  } catch (const Error& e) {
    return fail("error", e, 1);
  } catch (const std::exception& e) {
    return fail("internal error", e, 1);
  } catch (...) {
    pipeline::log_error("internal error: unknown exception");
    return 1;
  }
}
