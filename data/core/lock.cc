#include "data/core/lock.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <string>

#include "data/core/check.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

// "PID <n> (<command>)" as the owner wrote it, or "" when the file is empty or unreadable.
std::string Owner(int fd) {
  char buf[512];
  const ssize_t n = ::pread(fd, buf, sizeof(buf) - 1, 0);
  if (n <= 0) return "";
  std::string s(buf, static_cast<size_t>(n));
  while (!s.empty() && (s.back() == '\n' || s.back() == ' ')) s.pop_back();
  return s;
}

}  // namespace

OutputLock OutputLock::Acquire(const std::string& lock_path, const std::string& what,
                               const std::string& command) {
  const int fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  RIM_CHECK(fd >= 0) << "cannot lock " << what << ": cannot open '" << lock_path
                     << "': " << std::strerror(errno);
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    const std::string owner = Owner(fd);
    ::close(fd);
    RIM_CHECK(err == EWOULDBLOCK) << "cannot lock " << what << " ('" << lock_path
                                  << "'): " << std::strerror(err);
    RIM_FAIL()
        << what << " is in use by " << (owner.empty() ? std::string("another process") : owner)
        << ": another command is writing there; wait for it to finish or choose another output";
  }
  const std::string me = "PID " + std::to_string(::getpid()) + " (" + command + ")\n";
  if (::ftruncate(fd, 0) != 0 ||
      ::pwrite(fd, me.data(), me.size(), 0) != static_cast<ssize_t>(me.size())) {
    // The lock holds without the note; a second writer is still refused ("another process").
  }
  OutputLock lock;
  lock.fd_ = fd;
  lock.path_ = lock_path;
  return lock;
}

OutputLock OutputLock::Folder(const std::string& dir, const std::string& command) {
  RIM_CHECK(!dir.empty()) << command << ": empty output folder";
  std::error_code ec;
  fs::create_directories(dir, ec);
  RIM_CHECK(fs::is_directory(dir))
      << command << ": cannot create the output folder '" << dir << "'"
      << (ec ? ": " + ec.message() : std::string(" (a file of that name exists?)"));
  return Acquire((fs::path(dir) / kFolderLockName).string(), "'" + dir + "'", command);
}

OutputLock OutputLock::File(const std::string& path, const std::string& command) {
  const fs::path p(path);
  RIM_CHECK(!p.filename().empty())
      << command << ": '" << path << "' names a folder, not an output file";
  const fs::path parent = p.has_parent_path() ? p.parent_path() : fs::path(".");
  std::error_code ec;
  fs::create_directories(parent, ec);
  RIM_CHECK(fs::is_directory(parent)) << command << ": cannot create the folder of '" << path << "'"
                                      << (ec ? ": " + ec.message() : std::string());
  return Acquire((parent / ("." + p.filename().string() + ".rim-lock")).string(), "'" + path + "'",
                 command);
}

OutputLock::OutputLock(OutputLock&& other) noexcept
    : fd_(other.fd_), path_(std::move(other.path_)) {
  other.fd_ = -1;
}

OutputLock& OutputLock::operator=(OutputLock&& other) noexcept {
  if (this != &other) {
    Release();
    fd_ = other.fd_;
    path_ = std::move(other.path_);
    other.fd_ = -1;
  }
  return *this;
}

OutputLock::~OutputLock() { Release(); }

void OutputLock::Release() {
  if (fd_ < 0) return;
  if (::ftruncate(fd_, 0) != 0) {
    // only the owner note; the lock goes with the descriptor
  }
  ::flock(fd_, LOCK_UN);
  ::close(fd_);
  fd_ = -1;
}

}  // namespace rim
