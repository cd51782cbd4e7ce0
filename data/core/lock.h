// An exclusive lock on an output folder while a command writes into it (issue 17: two renders or
// two trainings into one --out interleaved their files). The lock is flock(2) on a small file in
// the folder, ".rim-lock", holding the owner's PID and command: a second writer is refused at
// once with "<folder> is in use by PID N (rim render)"; the kernel drops the lock when the owner
// exits, so a killed run never leaves a folder locked. A command that writes one file instead of
// a folder (rim pairs, rim mine, rim localize --out) locks that file's name in its folder
// (".<name>.rim-lock"), so two commands can still write different files side by side.
#pragma once

#include <string>

namespace rim {

class OutputLock {
 public:
  OutputLock() = default;  // holds nothing
  // Locks the folder `dir`, creating it when missing. `command` names the writer in the error a
  // second writer gets ("rim render"). Throws rim::Error when another process holds the lock.
  static OutputLock Folder(const std::string& dir, const std::string& command);
  // Locks the output file `path` (its folder is created when missing).
  static OutputLock File(const std::string& path, const std::string& command);

  OutputLock(OutputLock&& other) noexcept;
  OutputLock& operator=(OutputLock&& other) noexcept;
  OutputLock(const OutputLock&) = delete;
  OutputLock& operator=(const OutputLock&) = delete;
  ~OutputLock();

  bool held() const { return fd_ >= 0; }
  const std::string& lock_path() const { return path_; }
  void Release();

 private:
  static OutputLock Acquire(const std::string& lock_path, const std::string& what,
                            const std::string& command);
  int fd_ = -1;
  std::string path_;
};

// The name of the lock file in a locked folder (left in place: removing it would race).
constexpr const char* kFolderLockName = ".rim-lock";

}  // namespace rim
