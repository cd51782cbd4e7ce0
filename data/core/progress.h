// A terminal progress bar for long work: count, rate, ETA and free-form fields (loss, ...).
// Draws on stderr at most ~10 times per second; when stderr is not a terminal it prints a plain
// line every 10 % so logs stay readable. Thread-compatible (one owner).
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

namespace rim {

class ProgressBar {
 public:
  // total <= 0 means unknown (no percentage / ETA).
  ProgressBar(std::string label, int64_t total, bool enabled = true);
  ~ProgressBar();

  // Advances by n items; `postfix` (e.g. "loss=0.41") is shown after the rate.
  void Update(int64_t n = 1, const std::string& postfix = "");
  // Draws the final state and a newline. Called by the destructor if not called before.
  void Finish();

  int64_t count() const { return count_; }
  double ElapsedSeconds() const;

 private:
  void Draw(bool final_draw);

  std::string label_;
  int64_t total_;
  int64_t count_ = 0;
  bool enabled_;
  bool tty_;
  bool finished_ = false;
  int last_decile_ = -1;
  std::string postfix_;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_draw_;
};

// "1h02m", "3m07s", "12.3s".
std::string FormatDuration(double seconds);

}  // namespace rim
