// `ct4d info FILE`: any supported file's header as JSON on stdout.
#include <cstdio>

#include "commands.hpp"
#include "ct4d/ingest.hpp"
#include "outputs.hpp"

namespace ct4d::pipeline {

int run_info(const Context&, const InfoArgs& args) {
  require_input("file", args.file, false);  // a FIFO or device is refused, not waited on
  const std::string js = ingest::describe_file_json(args.file);
  std::printf("%s\n", js.c_str());
  return 0;
}

}  // namespace ct4d::pipeline
