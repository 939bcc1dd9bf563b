#pragma once
/// @file file_io.hpp
/// Checked, durable file output. Every byte written is checked (short writes, the final
/// close), the file is fsynced before it is renamed into place and the folder after, and
/// a failure leaves nothing under the final name. Library code and the CLI use these for
/// every output file, so a full disk is an error, never a truncated file reported as done.

#include <cstdint>
#include <string>
#include <string_view>

namespace ct4d {

/// The file every output folder of ct4d holds, naming the subcommand that wrote it
/// (`{"writer": "ct4d ingest"}`): `--force` replaces only such a folder, and ingest
/// recognises an earlier `ct4d export` inside an acquisition folder by it.
inline constexpr const char* kOutputMarker = ".ct4d-output";

/// Writes `data` to `path` through a unique temporary sibling: write, fsync, close, rename,
/// fsync of the folder. Throws OutputError naming the file and the system's reason; the
/// temporary file is removed and `path` is left as it was.
void write_file_atomic(const std::string& path, std::string_view data);

/// fsync of a file or a folder. Throws OutputError.
void sync_path(const std::string& path);

/// Checks that `path` holds exactly `expected_bytes` (a writer that lost bytes to a full
/// disk leaves a shorter file). Throws OutputError.
void check_file_size(const std::string& path, std::uint64_t expected_bytes);

/// fsyncs `tmp`, renames it to `path` and fsyncs the folder; on failure removes `tmp` and
/// throws OutputError.
void publish_file(const std::string& tmp, const std::string& path);

/// A name in `path`'s folder that no other writer uses: ".NAME.TAG-PID-N" (hidden, so a
/// folder scan never takes it for an output).
std::string temp_sibling(const std::string& path, const std::string& tag);

}  // namespace ct4d
