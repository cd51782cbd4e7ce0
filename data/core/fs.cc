#include "data/core/fs.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

#include "data/core/check.h"

namespace rim {

std::string ReadFileToString(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  RIM_CHECK(in.good()) << "cannot open '" << path << "': " << std::strerror(errno);
  std::ostringstream ss;
  ss << in.rdbuf();
  RIM_CHECK(!in.bad()) << "error while reading '" << path << "'";
  return ss.str();
}

uint64_t FileSize(const std::string& path) {
  struct stat st;
  RIM_CHECK(::stat(path.c_str(), &st) == 0)
      << "cannot stat '" << path << "': " << std::strerror(errno);
  RIM_CHECK(S_ISREG(st.st_mode)) << "'" << path << "' is not a regular file";
  return static_cast<uint64_t>(st.st_size);
}

void WriteFileAtomic(const std::string& path, const std::function<void(std::ostream&)>& write) {
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid());
  try {
    {
      std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
      RIM_CHECK(out.good()) << "cannot create '" << tmp << "': " << std::strerror(errno);
      write(out);
      out.flush();
      RIM_CHECK(out.good()) << "error while writing '" << tmp << "' (disk full?)";
    }
    FILE* f = std::fopen(tmp.c_str(), "rb");
    if (f) {
      ::fsync(fileno(f));
      std::fclose(f);
    }
    RIM_CHECK(std::rename(tmp.c_str(), path.c_str()) == 0)
        << "cannot rename '" << tmp << "' to '" << path << "': " << std::strerror(errno);
  } catch (...) {
    std::remove(tmp.c_str());
    throw;
  }
}

void WriteFileAtomic(const std::string& path, const std::string& contents) {
  WriteFileAtomic(path, [&](std::ostream& out) { out.write(contents.data(), contents.size()); });
}

}  // namespace rim
