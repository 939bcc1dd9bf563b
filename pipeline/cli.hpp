#pragma once
namespace ct4d::pipeline {
/// Parses the command line and runs one subcommand; returns the exit code. Throws
/// ct4d errors to main(), which maps them to exit codes.
int run_cli(int argc, char** argv);
}  // namespace ct4d::pipeline
