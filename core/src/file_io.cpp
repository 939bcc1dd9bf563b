#include "ct4d/core/file_io.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include "ct4d/core/errors.hpp"

namespace fs = std::filesystem;

namespace ct4d {

namespace {

std::string sys_reason(const char* what) { return std::string(what) + ": " + std::strerror(errno); }

std::string folder_of(const std::string& path) {
  const fs::path p(path);
  return p.has_parent_path() ? p.parent_path().string() : std::string(".");
}

void remove_quietly(const std::string& p) {
  std::error_code ec;
  fs::remove(p, ec);
}

}  // namespace

std::string temp_sibling(const std::string& path, const std::string& tag) {
  static std::atomic<unsigned> counter{0};
  const fs::path p(path);
  const std::string name = "." + p.filename().string() + "." + tag + "-" + std::to_string(::getpid()) + "-" +
                           std::to_string(counter.fetch_add(1));
  return (p.has_parent_path() ? p.parent_path() / name : fs::path(name)).string();
}

void sync_path(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw OutputError(path, sys_reason("open for fsync"));
  if (::fsync(fd) != 0 && errno != EINVAL && errno != EROFS) {  // EINVAL: a folder fsync unsupported
    const std::string r = sys_reason("fsync");
    ::close(fd);
    throw OutputError(path, r);
  }
  if (::close(fd) != 0) throw OutputError(path, sys_reason("close"));
}

void check_file_size(const std::string& path, std::uint64_t expected_bytes) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) throw OutputError(path, sys_reason("stat"));
  if (static_cast<std::uint64_t>(st.st_size) != expected_bytes)
    throw OutputError(path, "holds " + std::to_string(st.st_size) + " bytes of " + std::to_string(expected_bytes) +
                                " (disk full or I/O error)");
}

void publish_file(const std::string& tmp, const std::string& path) {
  try {
    sync_path(tmp);
    if (std::rename(tmp.c_str(), path.c_str()) != 0) throw OutputError(path, sys_reason("rename"));
  } catch (...) {
    remove_quietly(tmp);
    throw;
  }
  sync_path(folder_of(path));
}

void write_file_atomic(const std::string& path, std::string_view data) {
  const std::string tmp = temp_sibling(path, "tmp");
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) throw OutputError(path, sys_reason("create"));
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const std::string r = n < 0 ? sys_reason("write") : std::string("write: no progress");
      ::close(fd);
      remove_quietly(tmp);
      throw OutputError(path, r + " after " + std::to_string(done) + " of " + std::to_string(data.size()) + " bytes");
    }
    done += static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0) {
    const std::string r = sys_reason("fsync");
    ::close(fd);
    remove_quietly(tmp);
    throw OutputError(path, r);
  }
  if (::close(fd) != 0) {
    const std::string r = sys_reason("close");
    remove_quietly(tmp);
    throw OutputError(path, r);
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string r = sys_reason("rename");
    remove_quietly(tmp);
    throw OutputError(path, r);
  }
  sync_path(folder_of(path));
}

}  // namespace ct4d
